"""Where every benchmark puts its Markdown: printed, and written to ``benchmarks/results/``."""

from __future__ import annotations

from pathlib import Path


def publish(text: str, path: Path) -> None:
    """Print ``text`` and write it to ``path`` (its folder created if missing)."""
    print(text)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
