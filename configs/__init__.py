"""The packaged experiment configs: installed as ``branchbench.configs`` (see ``branchbench/packaged.py``).

This file makes the directory a regular package, which setuptools' editable installs map reliably.
"""
