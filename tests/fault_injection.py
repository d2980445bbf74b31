"""Kill a checkpointed training run at its K-th file-system operation, then resume it.

A run of MMD-IL (the oracle drives D_0, then 3 gated iterations) checkpoints into a directory. In a child
process, a Python audit hook counts every file-system operation on that directory (``open``, ``os.rename``,
``os.replace``, ``os.remove``, ``os.mkdir``, ``os.rmdir``, ``shutil.rmtree``, ...) and SIGKILLs the process at
the K-th one, as a power cut or the OOM killer would. A second child resumes from the same directory. With
``keep_partial=False`` the resumed run must equal an uninterrupted one (records and data, bit for bit); with
``keep_partial=True`` it must finish, keep every committed iteration, and its records must add up.

    python tests/fault_injection.py            # every K, both keep_partial settings (the full sweep)
    python tests/fault_injection.py --sample 6 # six K's drawn with a fixed seed (what CI runs)

``tests/test_fault_injection.py`` runs the sample; the sweep is marked slow there.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: CPython's audit events of file-system operations (os.replace raises "os.rename", os.unlink "os.remove")
EVENTS = {
    "open",
    "os.rename",
    "os.remove",
    "os.rmdir",
    "os.mkdir",
    "shutil.rmtree",
    "os.truncate",
    "os.link",
    "os.symlink",
    "os.chmod",
    "shutil.move",
    "shutil.copyfile",
}
ITERATIONS = 3
#: the loops a sweep can kill: MMD-IL at alpha, MMD-IL at a query rate, one learner behind a k-NN gate at a rate,
#: MMD-IL at alpha keeping the session log (train(record_steps=True): every step in the checkpoint too)
LOOPS = ("alpha", "rate", "gated", "steps")


def _under(arg, root: str) -> bool:
    if isinstance(arg, (str, bytes, os.PathLike)):
        path = os.fsdecode(os.fspath(arg))
        path = os.path.abspath(path)
        return os.path.commonpath([path, root]) == root
    return False


def child(ckpt: str, kill_at: int, keep_partial: bool, out: str, loop: str = "alpha") -> None:
    """Train with a checkpoint in ``ckpt``; SIGKILL at the ``kill_at``-th file operation on it (0: never);
    write the records, a hash of the data and the number of operations to ``out`` (JSON)."""
    root = os.path.abspath(ckpt)
    count, d0 = 0, None

    def hook(event, args):
        nonlocal count, d0
        if event in EVENTS and args and _under(args[0], root):
            count += 1
            if d0 is None and ".iteration_0000.tmp" in os.fsdecode(os.fspath(args[0])):
                d0 = count - 1  # the operations before D_0's commit: driving D_0, its answers streamed to pending/
            if count == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)

    sys.path.insert(0, str(HERE))
    from conftest import make_point_env, point_oracle

    from torchrl_mmdil import MMDIL, DecisionTreeLearner, RobotGatedDAgger

    common = dict(gamma=0.2, frames_per_iteration=20, seed=1, progress=False)
    if loop not in LOOPS:
        raise ValueError(f"loop must be one of {LOOPS}, got {loop!r}")
    if loop == "gated":  # one learner behind the k-NN gate at a query rate (its threshold state in the commit)
        algo = RobotGatedDAgger(
            make_point_env(), point_oracle, DecisionTreeLearner(max_depth=4), novelty="knn", query_rate=0.3, **common
        )
    else:  # MMD-IL at alpha = 0.2, or at a query rate
        rate = dict(query_rate=0.3) if loop == "rate" else dict(alpha=0.2)
        algo = MMDIL(make_point_env(), point_oracle, DecisionTreeLearner(max_depth=4), **rate, **common)
    sys.addaudithook(hook)  # after the imports: only the run's own operations count
    records = algo.train(
        ITERATIONS,
        demonstration_frames=30,
        checkpoint_dir=ckpt,
        keep_partial=keep_partial,
        record_steps=loop == "steps",
    )
    data = algo.buffer.all()
    digest = hashlib.sha256(data["observation"].numpy().tobytes() + data["action"].numpy().tobytes()).hexdigest()
    session = None
    if loop == "steps":  # the log read back (every file verified): its digest, and its rows per iteration
        from torchrl_mmdil.session import read_session

        rows = read_session(ckpt)
        h = hashlib.sha256()
        for key in sorted(rows.keys()):
            h.update(key.encode() + rows[key].contiguous().numpy().tobytes())
        counts = rows["iteration"].bincount(minlength=ITERATIONS + 1).tolist()
        from torchrl_mmdil.checkpoint import Checkpoint

        lost = [e["iteration"] for e in Checkpoint(ckpt, {}).read_state()["steps"] if e.get("lost")]
        # and the LeRobot dataset it exports (outside the checkpoint: no operation of it counts), file for file
        from torchrl_mmdil.export import to_lerobot

        exported = to_lerobot(ckpt, f"{out}.lerobot", "fault/injection")
        files = sorted(p for p in exported.rglob("*") if p.is_file())
        lerobot = {str(p.relative_to(exported)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}
        shutil.rmtree(f"{out}.lerobot")
        session = {"digest": h.hexdigest(), "rows_per_iteration": counts, "lost": lost, "lerobot": lerobot}
    Path(out).write_text(
        json.dumps(
            {
                "records": [r.as_dict() for r in records],
                "partial": [bool(r.partial) for r in records],
                "data": digest,
                "operations": count,
                "d0_operations": d0,
                "session": session,
            }
        )
    )


#: during a sweep, the runs are fresh processes forked from one that imported torch & co. once (``forkserver.py``);
#: outside one (None), real subprocesses
SERVER = None


def _spawn(ckpt: Path, kill_at: int, keep_partial: bool, out: Path, loop: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, __file__, "--child", str(ckpt), str(kill_at), str(int(keep_partial)), str(out), loop]
    if SERVER is not None:
        return SERVER.run(cmd, HERE, 300)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def reference(tmp: Path, loop: str = "alpha") -> dict:
    """An uninterrupted run: its records, data hash and number of file operations."""
    proc = _spawn(tmp / "ref", 0, False, tmp / "ref.json", loop)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-3000:])
    return json.loads((tmp / "ref.json").read_text())


def kill_and_resume(tmp: Path, kill_at: int, keep_partial: bool, ref: dict, loop: str = "alpha") -> str | None:
    """Kill at the ``kill_at``-th operation, resume; None if the resumed run is as it must be, else why not."""
    ckpt, out = tmp / f"k{kill_at}_{int(keep_partial)}", tmp / f"k{kill_at}_{int(keep_partial)}.json"
    killed = _spawn(ckpt, kill_at, keep_partial, out, loop)
    if killed.returncode != -signal.SIGKILL:
        return f"K={kill_at}: the first run was not killed (exit {killed.returncode}): {killed.stderr[-800:]}"
    resumed = _spawn(ckpt, 0, keep_partial, out, loop)
    if resumed.returncode != 0:
        return f"K={kill_at} keep_partial={keep_partial}: resume failed: {resumed.stderr[-1500:]}"
    got = json.loads(out.read_text())
    recs = got["records"]
    if [r["iteration"] for r in recs] != list(range(ITERATIONS + 1)):
        return f"K={kill_at}: resumed records are iterations {[r['iteration'] for r in recs]}"
    total = 0
    for r in recs:
        total += r["labels"]
        if r["cumulative_labels"] != total:
            return f"K={kill_at}: record {r['iteration']} counts {r['cumulative_labels']} labels, the sum is {total}"
    lost = [] if got["session"] is None else got["session"]["lost"]
    if got["session"] is not None:  # every whole iteration's steps logged; of a kept partial one, none (a partial
        # D_0: the fresh drive's steps, not the kept answers'); only a D_0 whose answers were all kept may be lost
        rows, want = got["session"]["rows_per_iteration"], [r["steps"] for r in recs]
        if lost and (lost != [0] or not keep_partial or rows[0] != 0):
            return f"K={kill_at} keep_partial={keep_partial}: the log says iterations {lost} were lost"
        for n, w, r, p in zip(rows, want, recs, got["partial"]):
            if p:
                expected = n < w if r["iteration"] == 0 else n == 0
            else:
                expected = n == 0 if r["iteration"] in lost else n == w
            if not expected:
                return f"K={kill_at}: the session log holds {rows} rows per iteration, the records {want} steps"
    if not keep_partial or not any(got["partial"]):
        if recs != ref["records"] or got["data"] != ref["data"]:
            return f"K={kill_at} keep_partial={keep_partial}: the resumed run differs from an uninterrupted one"
        if not lost and got["session"] != ref["session"]:
            return f"K={kill_at} keep_partial={keep_partial}: the session log differs from an uninterrupted run's"
    return None


def sweep(tmp: Path, sample: int | None = None, seed: int = 0, loop: str = "alpha") -> tuple[int, list[str]]:
    """Kill at every operation (or ``sample`` of them, drawn with ``seed``), both keep_partial settings for
    the full sweep, alternating for a sample; returns (cases run, failures)."""
    global SERVER
    from forkserver import ForkServer

    SERVER = ForkServer()
    try:
        return _sweep(tmp, sample, seed, loop)
    finally:
        SERVER.close()
        SERVER = None


def _sweep(tmp: Path, sample: int | None, seed: int, loop: str) -> tuple[int, list[str]]:
    ref = reference(tmp, loop)
    n = ref["operations"]
    if sample is None:
        cases = [(k, kp) for k in range(1, n + 1) for kp in (False, True)]
    else:  # a quarter of the points (at least 2, both keep_partial settings) while D_0 is driven, the rest after
        rng, d0 = random.Random(seed), ref["d0_operations"]
        if d0 is None:  # the reference never committed D_0: the harness, not the loop, is wrong
            raise RuntimeError("the reference run recorded no D_0 commit")
        early = min(max(2, sample // 4), d0, sample)
        late = min(sample - early, n - d0)
        ks = sorted(rng.sample(range(1, d0 + 1), early)) + sorted(rng.sample(range(d0 + 1, n + 1), late))
        cases = [(k, bool(j % 2)) for j, k in enumerate(ks)]
    failures = [f for k, kp in cases if (f := kill_and_resume(tmp, k, kp, ref, loop)) is not None]
    return len(cases), failures


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        ckpt, kill_at, keep_partial, out, loop = sys.argv[2:7]
        child(ckpt, int(kill_at), bool(int(keep_partial)), out, loop)
        return
    import tempfile

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sample", type=int, default=None, help="kill at this many operations only (default: every one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--loop", choices=LOOPS, default="alpha", help="which loop is killed (default: MMD-IL at alpha)")
    args = p.parse_args()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        cases, failures = sweep(Path(tmp), args.sample, args.seed, args.loop)
    print(f"{args.loop}: {cases} kill points, {len(failures)} failures ({time.perf_counter() - start:.0f} s)")
    for f in failures:
        print(" -", f)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
