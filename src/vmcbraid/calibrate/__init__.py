"""The twin from the plant's own logs: a recording turned into a story, the room fitted to it,
and the reality gap between two runs (docs/calibrate.md)."""
