"""docs/messages.md names every message type and topic of common/messages.py."""

from common import messages as M

from ..conftest import REPO


def test_messages_doc_is_complete() -> None:
    text = (REPO / "docs" / "messages.md").read_text()
    for name, cls in M.REGISTRY.items():
        assert f"## {name} (version {cls.VERSION})" in text, name
        for fname, _, _ in cls._FIELDS:
            assert f"`{fname}`" in text
    for topic in M.TOPIC_TYPES:
        assert f"`{topic}`" in text, topic
