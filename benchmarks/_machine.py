"""Machine description printed with every benchmark (ratios are only compared within one run), and the
shared best-of timer."""
import os
import platform
import time

import torch


def machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__}


def timed(fn, repeat: int):
    """``(best wall seconds of `repeat` calls, result of a warm-up call)``."""
    out = fn()  # warm-up, and the result
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def best_times(fns, repeat: int) -> dict:
    """Best wall time of each ``fns[name]()`` over ``repeat`` rounds, the rounds interleaved (the machine's
    state moves every variant alike), after one warm-up call each."""
    for fn in fns.values():
        fn()
    best = {k: float("inf") for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best
