"""Sweeps: many perturbed simulations from one TOML file, run, resumed and summarised.

    spec       the file format: reading and checking a sweep file, the plan of its runs, the rows
    execute    running a plan in chunks (local threads or Ray), resume, runs.csv and sweep.json
    figures    the summary figures of a finished sweep
    recording  chosen runs simulated again with their series, into one Rerun recording

The imports point one way: execute -> figures, recording -> spec. Nothing here imports the
command line; ``cli`` imports ``execute`` when the command is ``sweep``.
"""
