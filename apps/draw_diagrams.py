#!/usr/bin/env python3
"""Write diagrams/<name>.dot and diagrams/<name>.svg for every diagram the project builds.

    python apps/draw_diagrams.py            # all diagrams into diagrams/
    python apps/draw_diagrams.py --out DIR --only station

Needs Graphviz's ``dot`` (Debian package ``graphviz``).
"""


from pathlib import Path

from wslip_drake.catalog import diagram_builders
from wslip_drake.cli import ArgumentParser, UsageError, run_app
from wslip_drake.visualization import write_diagram_graph


def main(argv=None) -> int:
    builders = diagram_builders()
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "diagrams"),
                        help="output folder (default: the repository's diagrams/)")
    parser.add_argument("--only", action="append", default=None, metavar="NAME",
                        help=f"draw only these diagrams (any of: {', '.join(builders)})")
    args = parser.parse_args(argv)
    names = args.only or list(builders)
    unknown = [n for n in names if n not in builders]
    if unknown:
        raise UsageError(f"--only: unknown diagram {unknown[0]!r}; allowed: {', '.join(builders)}")
    for name in names:
        diagram = builders[name]()
        _, svg = write_diagram_graph(diagram, args.out, name)
        print(f"wrote {svg}")
    return 0


if __name__ == "__main__":
    run_app(main)
