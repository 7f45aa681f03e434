"""docs/messages.md is the reference generated from common/messages.py."""

from quadscout.common import messages as M

from ..conftest import REPO


def test_messages_doc_is_the_generated_reference() -> None:
    text = (REPO / "docs" / "messages.md").read_text()
    assert text == M.markdown_reference(), (
        "docs/messages.md is stale: python -c \"from quadscout.common.messages import markdown_reference; "
        "open('docs/messages.md','w').write(markdown_reference())\"")
    for name in M.REGISTRY:
        assert f"## {name} " in text
