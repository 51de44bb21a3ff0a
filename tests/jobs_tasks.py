"""Tasks for ``training.jobs.run_all`` to schedule in the tests: a module light enough that
the processes it spawns start in a fraction of a second (a test module imports much more)."""

import io
import os
import time

import torch
from tqdm import tqdm


def task(settings):
    """Fails unless the tasks it needs left their files, then takes its seconds and leaves its
    own; returns its name, pid, torch threads and the terminal line of its progress bars."""
    folder, name, needs, fail, seconds = settings
    missing = [n for n in needs if not (folder / n).exists()]
    if fail or missing:
        raise RuntimeError(f"{name}: " + ("failed" if fail else f"started before {', '.join(missing)} ended"))
    time.sleep(seconds)
    (folder / name).write_text("")
    with tqdm(total=1, file=io.StringIO()) as bar:
        line = abs(bar.pos), bar.leave  # tqdm keeps a given position as -position
    return {"name": name, "pid": os.getpid(), "threads": torch.get_num_threads(), "line": line}
