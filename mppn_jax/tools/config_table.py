"""docs/usage.md's Config table, made from the fields' declarations (``mppn_jax.fields``).

``python -m mppn_jax.tools.config_table`` prints it; ``--write`` replaces the block between the
markers in docs/usage.md (tests/test_fields.py fails while the committed table is stale).
"""

from __future__ import annotations

import argparse
import os

BEGIN, END = "<!-- fields:begin (python -m mppn_jax.tools.config_table --write) -->", "<!-- fields:end -->"
USAGE = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "docs", "usage.md")


def table() -> str:
    from mppn_jax import fields
    from mppn_jax.runner.config import PARTS

    return fields.markdown(PARTS)


def write(path: str = USAGE) -> None:
    """Replace the table between the markers of ``path`` (atomically)."""
    from mppn_jax.runner.checkpoint import atomic_write_bytes

    text = open(path, encoding="utf-8").read()
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{BEGIN}\n\n{table()}\n{END}{tail}"
    atomic_write_bytes(path, lambda fh: fh.write(new.encode("utf-8")))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m mppn_jax.tools.config_table", description=__doc__.split("\n")[0])
    parser.add_argument("--write", action="store_true", help=f"rewrite the table in {USAGE}")
    args = parser.parse_args(argv)
    if args.write:
        write()
    else:
        print(table(), end="")


if __name__ == "__main__":
    main()
