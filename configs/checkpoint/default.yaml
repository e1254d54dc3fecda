# Checkpoints of every tracker run (experiments/checkpoint.py): <run dir>/checkpoint.pt, written atomically
# every `every` tracker steps, at the end of every method and on Ctrl-C; removed when the run finishes.
# The same command with the same hydra.run.dir (or resume=true) continues from it.
every: 10    # tracker steps between checkpoints; 0: no checkpoints (a re-run starts over)
keep: false  # keep checkpoint.pt after the run finished
