"""docs/security.md's table of who may publish what is the one common/access.py generates for the default stack."""

from quadscout.common import access
from quadscout.common.config import load_config

from ..conftest import REPO


def test_the_security_doc_has_the_generated_table() -> None:
    cfg = load_config(None, check_services=False)
    table = access.markdown_table(cfg.stack.vehicle, cfg.stack.services, cfg.stack.producers)
    text = (REPO / "docs" / "security.md").read_text()
    assert table in text, ("docs/security.md's table is stale: regenerate it with access.markdown_table(...)\n"
                           + table)
