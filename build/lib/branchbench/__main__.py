from branchbench.cli import app

app(prog_name="branchbench")
