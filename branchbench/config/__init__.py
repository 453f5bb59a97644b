"""The experiment as data: the typed, validated config and where it comes from.

Holds the config's sections and the whole experiment (pydantic, ``extra="forbid"``, a unit in every field),
TOML loading with ``extends``, ``--set`` and command-line overrides, the resolved config written back as
TOML, the packaged configs, the planner-variant registry (a config names its variants), and branch files
(``configs/branches/*.toml``: a real-looking branch for the simulation) with their generator.

May import: ``branchbench.io``, ``branchbench.geometry``, ``branchbench.errors``.
"""
