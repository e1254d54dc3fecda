# Time stepping.  Rotating scenes: `steps_per_revolution` uniform steps per 2π (24 → 15° per step;
# RK4 error per revolution is far below the method errors at this size).  Translation: `steps` steps
# over the whole move.
steps_per_revolution: 24
steps: 24
