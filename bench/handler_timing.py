"""Wall time per call of systems' event handlers, for the benchmarks.

A handler is bound when its system is built, so wrap the class methods
before building the diagram whose handlers should be timed.
"""

import contextlib
import time


@contextlib.contextmanager
def timed_handlers(handlers: dict, times: dict):
    """While active, each ``handlers[key] = (cls, method_name)`` appends its
    wall time per call [ms] to ``times[key]`` (a list per key); restored on exit."""
    originals = {key: getattr(cls, name) for key, (cls, name) in handlers.items()}

    def timed(key, original):
        def wrapper(*args, **kwargs):
            tic = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                times[key].append(1e3 * (time.perf_counter() - tic))
        return wrapper

    try:
        for key, (cls, name) in handlers.items():
            setattr(cls, name, timed(key, originals[key]))
        yield times
    finally:
        for key, (cls, name) in handlers.items():
            setattr(cls, name, originals[key])
