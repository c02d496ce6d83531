"""The timing rule of the peer benchmarks: the median wall time of `reps` calls after `warm`
untimed ones (the figure the crate's `descsynth bench` and criterion benches report)."""
import time


def bench(fn, reps=10, warm=2):
    """Median seconds of `reps` timed calls of `fn` after `warm` warm-up calls."""
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    ts.sort()
    return ts[len(ts) // 2]
