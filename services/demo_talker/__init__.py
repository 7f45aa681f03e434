"""Demo: a tiny time source that publishes a sonar-like Range (the foundation's smoke test)."""
