"""The PyBullet benchmark that stands in for the paper's real-world setup (§IV).

- ``env.Env``: one episode of one task (or a scene with every main object), head camera, 11-d actions at
  5 Hz over 240 Hz physics, milestones and success from simulator state.
- ``tasks``: the task registry (``TASKS``, ``get_task``, ``suite_tasks('paper9' | 'all' | 'transfer')``),
  initial-state samplers and the judge.
- ``experts``: the scripted robot expert, the simulated human, ``run_episode(task, seed, ...)``.
- ``world`` / ``robot`` / ``hand`` / ``cabinet`` / ``objects`` / ``randomize``: the scene's parts.
"""


def _import_pybullet_quietly() -> None:
    """pybullet's C module writes its build time to stderr when first imported, which would put a line above every
    simulator command's output, and above its one-line errors. It is imported here, once, with stderr muted."""
    import os
    import sys

    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # a stderr without a file descriptor: nothing to mute
        import pybullet  # noqa: F401

        return
    sys.stderr.flush()
    saved, null = os.dup(fd), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, fd)
        import pybullet  # noqa: F401
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(null)


_import_pybullet_quietly()
