"""Rerun recordings of runs and the viewer that shows them; the one door to rerun-sdk.

    scene    the model's bodies and geoms as Rerun entities, entity path rules
    log      ``RerunLogger``: a run's series and scene, streamed or saved, with its blueprint
    compare  several runs in one recording, one layout per run
    viewer   the real Rerun viewer, headless, rendering recordings to PNGs

Imported only by the command line, the studies and the sweep, and only when a recording is
asked for: a plain simulation never loads rerun-sdk.
"""
