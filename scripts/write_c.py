"""Write the generated C of a few systems, to compare two versions of the package byte for byte.

For each system (the manifold ``benchmarks/qp_anchor.build`` makes: ``circle``, ``arm7``, ``7x35``, ...)
and the one ``--level``: the compiled step's sources that ``SafetyLayer`` compiles
(``ControllerSource.write_step``) for the discrete and the Euler discretisation, in that order, then
``manifold.generate_c`` (every Function, into ``all-after-LEVEL``), each into its own folder under
``OUT/SYSTEM/``. One level a process, so that a package that builds its Functions on first use writes
each step's C before it has built the other level's maps.

    python scripts/write_c.py OUT --level velocity [--systems circle,arm7,7x35]

Compare two packages (one checked out with ``git worktree add --detach /tmp/before main``):

    for level in velocity acceleration; do
      PYTHONPATH=/tmp/before python scripts/write_c.py /tmp/c_before --level $level
      python scripts/write_c.py /tmp/c_after --level $level; done
    diff -r /tmp/c_before /tmp/c_after && echo identical
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from qp_anchor import build  # noqa: E402
from roscom_opt.controller import ControllerSource  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--level", choices=("velocity", "acceleration"), required=True)
    parser.add_argument("--systems", default="circle,arm7,7x35")
    args = parser.parse_args()
    for system in args.systems.split(","):
        m, _ = build(system)  # the manifold and its home pose
        for discretisation in ("discrete", "euler"):
            folder = args.out / system / f"{args.level}-{discretisation}"
            ControllerSource(m, args.level, discretisation, "step").write_step(folder, "scripts/write_c.py")
            print(f"{system}: wrote {folder}", flush=True)
        m.generate_c(args.out / system / f"all-after-{args.level}", name="manifold")


if __name__ == "__main__":
    main()
