"""A training for ``paper.train_all`` to schedule in the tests: a module light enough that
the processes it spawns start in a fraction of a second (a test module imports torch)."""

import os
import time


def training(settings):
    """Fails unless the runs it needs are there, then takes its seconds and leaves its own;
    returns its name and pid."""
    folder, name, needs, fail, seconds = settings
    missing = [n for n in needs if not (folder / n).exists()]
    if fail or missing:
        raise RuntimeError(f"{name}: " + ("failed" if fail else f"started before {', '.join(missing)} ended"))
    time.sleep(seconds)
    (folder / name).write_text("")
    return {"name": name, "pid": os.getpid()}
