"""In-process harnesses: `quav simulate`, `quav paper`, `quav dataset`, and their metrics."""
