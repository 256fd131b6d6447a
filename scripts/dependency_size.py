"""What one dependency costs an install: the disk size of it and of what only it pulls in.

Usage: python scripts/dependency_size.py DISTRIBUTION   (in the environment to measure, e.g. .venv)

Sizes are the files each distribution's RECORD lists, as installed. A package that another
installed distribution (other than roscom-opt, which is what asks for DISTRIBUTION) also
requires is left out, since removing DISTRIBUTION would keep it.
"""
import importlib.metadata as md
import re
import sys


def _key(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requires(name: str) -> list[str]:
    found = []
    for requirement in md.distribution(name).requires or []:
        if "extra ==" not in requirement:
            found.append(_key(re.split(r"[ ;<>=!~\[(]", requirement, maxsplit=1)[0]))
    return found


def closure(root: str) -> set[str]:
    """``root`` and every installed distribution it requires, transitively."""
    seen, todo = set(), [_key(root)]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        try:
            md.distribution(name)
        except md.PackageNotFoundError:
            continue
        seen.add(name)
        todo.extend(_requires(name))
    return seen


def size_bytes(name: str) -> int:
    files = md.distribution(name).files or []
    return sum(path.stat().st_size for path in (f.locate() for f in files) if path.is_file())


def main(root: str) -> None:
    pulled = closure(root)
    kept = set()
    for dist in md.distributions():
        name = _key(dist.metadata["Name"])
        if name not in pulled and name != "roscom-opt":
            kept |= closure(name)
    only = sorted(pulled - kept)
    total = 0
    for name in only:
        size = size_bytes(name)
        total += size
        print(f"{name:28s} {size / 1e6:8.1f} MB")
    print(f"{'total (' + str(len(only)) + ' distributions)':28s} {total / 1e6:8.1f} MB")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
