"""Waiting for a condition in tests: a generous deadline and a clear failure, never a timed assertion."""
import time


def wait_for(condition, what: str = "condition", timeout_s: float = 20.0, poll_s: float = 0.01):
    """condition's first truthy value; AssertionError naming what when it has none within timeout_s."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)
