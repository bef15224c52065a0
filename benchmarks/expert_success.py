"""Success rate of the scripted robot expert and the simulated human, per task (issue 3: ≥ 95% on 50 seeds).

    python benchmarks/expert_success.py --suite all --seeds 50
    python benchmarks/expert_success.py --suite paper9 --seeds 10 --embodiment robot

Episodes run without rendering (success is judged from simulator state, which the camera does not touch).
Seeds are the episode seeds 0..N−1 with scene seed = episode seed, as ``run_episode`` defaults to.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from collections import Counter


def _one(args):
    task, seed, emb = args
    from v2r.sim.experts import run_episode

    ep = run_episode(task, seed, embodiment=emb, camera="head" if emb == "robot" else "hindsight", render=False)
    return task, emb, seed, ep.success, ep.result["progress"], len(ep.actions)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default="all")
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--embodiment", default="both", choices=("robot", "human", "both"))
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--only", default="", help="keep only tasks whose name contains this")
    a = ap.parse_args()
    from v2r.sim.tasks import suite_tasks

    embs = ("robot", "human") if a.embodiment == "both" else (a.embodiment,)
    tasks = [t for t in suite_tasks(a.suite) if a.only in t]
    if not tasks:
        raise SystemExit(f"no task of suite {a.suite!r} contains {a.only!r}")
    work = [(t, s, e) for t in tasks for e in embs for s in range(a.seeds)]
    t0 = time.perf_counter()
    ok, lengths, fails = Counter(), Counter(), {}
    with mp.get_context("fork").Pool(a.workers) as pool:
        for task, emb, seed, success, progress, length in pool.imap_unordered(_one, work, chunksize=4):
            ok[task, emb] += success
            lengths[task, emb] += length
            if not success:
                fails.setdefault((task, emb), []).append(f"{seed}:{progress}")
    print(f"{'task':58s} " + " ".join(f"{e:>14s}" for e in embs) + "   mean length")
    worst = 1.0
    for t in tasks:
        rates = [ok[t, e] / a.seeds for e in embs]
        worst = min(worst, *rates)
        cells = " ".join(f"{ok[t, e]:>3d}/{a.seeds} {r:5.0%}  " for e, r in zip(embs, rates))
        lens = " ".join(f"{lengths[t, e] / a.seeds:5.1f}" for e in embs)
        print(f"{t:58s} {cells}   {lens}")
    for e in embs:
        n = sum(ok[t, e] for t in tasks)
        print(f"overall {e}: {n}/{len(tasks) * a.seeds} = {n / (len(tasks) * a.seeds):.1%}")
    print(f"worst task rate: {worst:.0%}; {len(work)} episodes in {time.perf_counter() - t0:.0f} s")
    for (t, e), f in sorted(fails.items()):
        print(f"  failed {e:5s} {t}: seed:milestones {', '.join(sorted(f, key=lambda x: int(x.split(':')[0])))}")


if __name__ == "__main__":
    main()
