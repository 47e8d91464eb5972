"""Write every example shot into a folder: ``python -m examples.build OUTDIR``.

Each shot goes to ``OUTDIR/<name>/<name>.usda`` with its side-car files (textures) next to it;
one line is printed per file written. Exit codes: 0 done, 2 usage error.
"""

from __future__ import annotations

import pathlib
import sys


def build(outdir) -> list[pathlib.Path]:
    """Author all shots of :data:`examples.SHOTS` under ``outdir``; returns the files written."""
    from examples import SHOTS

    written = []
    for name, module in SHOTS.items():
        usda = module.author(pathlib.Path(outdir) / name / f"{name}.usda")
        written.append(usda)
        written.extend(usda.with_name(sidecar) for sidecar in getattr(module, "SIDECARS", ()))
    return written


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or args[0].startswith("-"):
        print("usage: python -m examples.build OUTDIR", file=sys.stderr)
        return 2
    for path in build(args[0]):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
