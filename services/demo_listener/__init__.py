"""Demo: listens to the talker's Range and republishes its running mean (the foundation's smoke test)."""
