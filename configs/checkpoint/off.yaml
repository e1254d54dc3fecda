# No checkpoints: an interrupted run starts over (`checkpoint=off`, or checkpoint.every=0).
every: 0
keep: false
