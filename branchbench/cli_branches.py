"""The ``branches`` commands: generate a family of branch files from published ranges, and draw one.

Each command is its options and one call into the stage that does the work
(:mod:`branchbench.config.branch_generator`, :mod:`branchbench.report.branch_figure`); nothing heavy is
imported until a command runs. Randomness starts here, and only here: ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from branchbench.cli_errors import OneLineErrors, user_errors

branches_app = typer.Typer(
    name="branches",
    cls=OneLineErrors,
    rich_markup_mode=None,
    help="Branch files (configs/branches/*.toml): generate a family from published ranges, or draw one.",
    no_args_is_help=True,
)


@branches_app.command("generate")
def branches_generate_cmd(
    out: Annotated[Path, typer.Option("--out", help="Directory to write the family into (created).")],
    seed: Annotated[int, typer.Option("--seed", min=0, help="Random seed, >= 0: the family it gives.")],
    n: Annotated[int, typer.Option("--n", min=1, max=10000, help="Branches in the family [count].")] = 30,
    force: Annotated[
        bool,
        typer.Option(
            "--force", help="Write into a directory that is not empty (its old branch-*.toml are removed)."
        ),
    ] = False,
) -> None:
    """Write N branch files (branch-000.toml ...) and family.json (seed, count, ranges) into OUT: apple and
    cherry lateral shoots drawn from the ranges of branchbench.config.branch_generator. The same seed gives
    the same files, byte for byte."""
    with user_errors():
        import numpy as np

        from branchbench.config.branch_generator import family_texts, generate_family, write_family

        family = generate_family(n, np.random.default_rng(seed))
        paths = write_family(family_texts(family, seed), out, force=force)
        typer.echo(f"wrote {len(paths) - 1} branch files and {paths[-1].name} in {out}")


@branches_app.command("show")
def branches_show_cmd(
    path: Annotated[Path, typer.Argument(help="A directory of branch files, or one branch file.")],
    out: Annotated[
        Path | None, typer.Option("--out", help="Figure file (.png, .pdf, .svg). Default: PATH/branches.png.")
    ] = None,
) -> None:
    """Draw every branch file in PATH in one figure: rest shape from above and from the side, radius along
    s, and the masses and knots along s/L."""
    with user_errors():
        from branchbench.report.branch_figure import write_branch_figure

        target = out if out is not None else (path if path.is_dir() else path.parent) / "branches.png"
        written, count = write_branch_figure(path, target)
        typer.echo(f"wrote {written} ({count} branches)")
