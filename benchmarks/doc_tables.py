"""Replace a benchmark's generated block in a Markdown file (``--write-docs`` of the benchmarks)."""

from __future__ import annotations


def replace_block(path: str, begin: str, end: str, block: str) -> None:
    """Put ``block`` between the first ``begin`` marker of ``path`` and the next ``end`` marker after it."""
    with open(path) as f:
        doc = f.read()
    i = doc.index(begin) + len(begin)
    j = doc.index(end, i)
    with open(path, "w") as f:
        f.write(doc[:i] + "\n" + block + "\n" + doc[j:])
    print(f"wrote the table into {path}")
