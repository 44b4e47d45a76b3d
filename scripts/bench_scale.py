"""Time and peak memory of every stage of the stack at fleet size, in one run.

    python scripts/bench_scale.py [--agents 16 64 128 256] [--stages check,project-newton,...]
                                  [--limit S] [--stage-limit S] [--quick] [--json FILE]
                                  [--seeds 5 6 7]

Instances: for N = 128 and 256 instance 0 of the suites SCALE128 / SCALE256 (agent-dense,
16 agents and 6.25 cylinders per square metre, amax on every robot); for other N
``generate("agent-dense", seed=0, n_agents=N, n_obstacles=round(6.25 * side^2))``, the same
densities (side = max(1, sqrt(N / 16)) m).

Stages (``--stages``, comma-separated, in this order):

- ``check``: the referee on the straight line (infeasible: many near pairs and violations).
- ``project-newton``, ``project``: what ``pdmsim project`` runs on the straight line,
  ``planners.repair.repair`` (the local projection, then the repair's other starts where it
  does not certify) with ``method="newton"`` and with the default method, cold (the first
  projection in a fresh process); then warm (``warm=`` the cold result) where the cold one
  took under a quarter of the limit. Feasible = the projection's verdict (``check`` with the
  tracker's margins); the note names the start it came from (``input``, ``rerouted`` or
  ``prioritized``).
- ``project-free-newton``, ``project-free``: the same on the straight line of the
  cylinder-free instance ``generate("agent-dense", seed=5, n_agents=N, n_obstacles=0)``,
  where the projection converges from its input at every size (the projection's own growth);
  ``project-free-warm``: the warm projection there, the cold result perturbed by seeded noise
  of 5 mm and projected from it (``bench_scale_projection.py`` has the details). The
  projection stages' CPU column is the projection's alone. ``--seeds S S ...`` runs these
  three stages on the instances of those generator seeds (each in its own child) and reports
  per size the medians of wall time, CPU, outer iterations and CPU per outer iteration (one
  instance's iteration count is noise-prone), each instance's figures in the note; the
  summary then has a table of the median outer iterations and CPU per outer iteration with
  their exponents.
- ``pp``, ``pdm``, ``dm``: the registry's planners (``time_limit`` = the limit; for pdm/dm the
  hard stop of the sampling loop's projections, ``SamplerOptions.time_limit``; the stage's
  own kill below ends any stage that overruns).
- ``world``: ``build_world`` (MJCF text and MuJoCo's compile).
- ``execute``: ``simulate`` of the first feasible plan of the stages above (else the straight
  line, marked ``straight``: it collides), recording frames at the video rate; reports sim time
  / wall time and the contact events.
- ``execute-feasible``: ``simulate`` of a plan that passes ``check`` with the tracker's
  margins and moves every robot, whatever the planners above managed: the cylinder-free
  instance above projected from its straight line by ``newton`` (its own hard stop, at least
  180 s; the projection's CPU is in the note, not in the stage's).
- ``render``: the frames of that run at 320x240 as ``simulate --video`` draws them (plan,
  trails, numbers, clock), seconds per frame after the first (GL set-up) frame; with
  ``execute`` in the same child as its simulation (the two share its time and memory).
- ``plot``: ``plot_plan`` of that plan to a PNG.

Each stage runs in a child process (forked), so a stage's memory is its own: ``peak`` is the
child's peak resident set (MiB, the interpreter and libraries included) and ``+MiB`` its growth
above the child's resident set before the stage; ``stage CPU`` is the child's CPU time for the
whole stage (set-up included; for ``execute`` and ``execute-feasible`` the simulation alone,
as their wall time: the world is built before, ``world`` measures that), which a loaded
machine inflates less than wall time. ``--limit`` [s] is each
planner's time limit; a planner still running at 1.5 x limit + 30 s, any other stage at
``--stage-limit`` s, is killed and reported as ``killed``. Growth exponents:
log(t_b / t_a) / log(N_b / N_a) between 64 and 256 agents (or the two largest sizes
measured), of the wall times (``exp``) and of the stage CPU times (``exp CPU``). Wall time on a
shared machine: compare figures of one run only.
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pdmsim  # noqa: E402,F401 - before numpy: one BLAS thread, as on the command line (pdmsim.threads)
from bench_scale_projection import FREE_SEED, free_plan  # noqa: E402
from bench_scale_projection import RUNNERS as PROJECTION_RUNNERS  # noqa: E402
from bench_scale_projection import SEEDED, median_row  # noqa: E402
from pdmsim.scenario import Scenario  # noqa: E402

STAGES = ("check", "project-newton", "project", "project-free-newton", "project-free", "project-free-warm",
          "pp", "pdm", "dm", "world", "execute", "execute-feasible", "render", "plot")
PLANNING = ("project-newton", "project", "project-free-newton", "project-free", "project-free-warm", "pp", "pdm",
            "dm", "execute-feasible")  # stopped at 1.5 x their limit + 30 s
SUITE_OF = {128: "SCALE128", 256: "SCALE256"}
CYLINDERS_PER_M2 = 6.25
RENDER_FRAMES = 10
FREE_LIMIT_S = 180.0  # execute-feasible: its projection's hard stop (at least the planner limit)


def instance(n: int) -> Scenario:
    """The scenario measured at ``n`` agents (module docstring)."""
    from pdmsim.bench.suites import SUITES_DIR, load_suite

    name = SUITE_OF.get(n)
    if name and (SUITES_DIR / f"{name}.json").exists():
        return load_suite(name).scenarios[0]
    from pdmsim.generators import generate

    side = max(1.0, math.sqrt(n / 16.0))
    return generate("agent-dense", seed=0, n_agents=n, n_obstacles=round(CYLINDERS_PER_M2 * side * side))


# ---------------------------------------------------------------------------- stages
# Each returns a dict: "time" [s] (the measured part), optional "plan" (N, H, 2) feasible or
# None, and "note" (what else was seen).


def _feasible(scn, P) -> bool:
    from pdmsim.constraints import check

    return P is not None and bool(check(scn, P).feasible)


def st_check(scn, limit, plan):
    from pdmsim.constraints import check

    X = scn.straight_line()
    t = time.perf_counter()
    rep = check(scn, X)
    return {"time": time.perf_counter() - t, "note": f"straight line feasible={rep.feasible}"}


def _planner(name):
    def run(scn, limit, plan):
        from planners import registry

        if not registry.available(name):
            return {"time": None, "note": "not available here"}
        t = time.perf_counter()
        out = registry.plan(name, scn, seed=0, time_limit=limit)
        el = time.perf_counter() - t
        ok = _feasible(scn, out.trajectories)
        return {"time": el, "plan": out.trajectories if ok else None, "feasible": ok,
                "note": f"feasible={ok}" + ("" if out.trajectories is not None else " (no plan)")}
    return run


def st_world(scn, limit, plan):
    from pdmsim.world import build_world

    t = time.perf_counter()
    w = build_world(scn)
    return {"time": time.perf_counter() - t, "note": f"{w.model.ngeom} geoms"}


def _run(scn, plan):
    from pdmsim.execute import simulate
    from pdmsim.pipeline import VIDEO_FPS
    from pdmsim.world import TIMESTEP, build_world

    w = build_world(scn)
    every = max(1, int(round(1.0 / (VIDEO_FPS * TIMESTEP))))
    c0 = time.process_time()
    ex = simulate(scn, plan, world=w, record_every=every)
    return w, ex, time.process_time() - c0


def _execution(ex, cpu: float) -> dict:
    """The row of a run: its wall time and CPU time (the simulation, the world built before)."""
    return {"time": ex.wall_time_s, "ratio": ex.sim_time_s / ex.wall_time_s, "cpu": cpu,
            "note": f"{ex.sim_time_s:.2f} s simulated: {ex.sim_time_s / ex.wall_time_s:.2f}x real "
                    f"time (loop {ex.sim_time_s / ex.loop_wall_time_s:.2f}x; "
                    f"{ex.sim_time_s / cpu:.2f}x on CPU), {ex.contacts} contact events"}


def st_execute(scn, limit, plan, render=False):
    w, ex, cpu = _run(scn, plan)
    out = {"render": _frames(w, ex, plan)} if render else {}
    return {**out, **_execution(ex, cpu)}


def st_execute_feasible(scn, limit, plan):
    """``simulate`` of a plan that passes ``check`` with the tracker's margins, moving every
    robot: the cylinder-free instance ``generate("agent-dense", seed=FREE_SEED, n_agents=N,
    n_obstacles=0)`` (same robots' density) projected from its straight line by ``newton``."""
    free, res, made = free_plan(scn.n_agents, stage_limit("execute-feasible", limit))
    if not res.feasible:  # the referee's verdict with the tracker's margins (the projection's default)
        return {"time": None, "note": f"no plan: newton found none with margins ({made:.1f} s CPU)"}
    out = _execution(*_run(free, res.positions)[1:])
    out["note"] = f"[newton, no cylinders, seed {FREE_SEED}; plan made in {made:.1f} s CPU] " + out["note"]
    return out


def st_render(scn, limit, plan):
    return _frames(*_run(scn, plan)[:2], plan)


def _frames(w, ex, plan):
    from pdmsim.playback import execution_frames

    frames = execution_frames(w, ex, width=320, height=240, plan=plan)
    next(frames)  # GL context and scene set-up
    t, cpu = time.perf_counter(), time.process_time()
    k = 0
    for k, _ in enumerate(frames, 1):
        if k >= RENDER_FRAMES:
            break
    el = time.perf_counter() - t
    return {"time": el / max(k, 1), "cpu": (time.process_time() - cpu) / max(k, 1),
            "note": f"s per frame over {k} frames at 320x240 (CPU per frame in the CPU column)"}


def st_plot(scn, limit, plan):
    from pdmsim.plot import plot_plan

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        plot_plan(scn, plan, Path(tmp) / "plan.png")
        return {"time": time.perf_counter() - t, "note": "PNG"}


RUNNERS = {"check": st_check, **PROJECTION_RUNNERS, "pp": _planner("pp"),
           "pdm": _planner("pdm"), "dm": _planner("dm"), "world": st_world,
           "execute": st_execute, "execute-feasible": st_execute_feasible, "render": st_render,
           "plot": st_plot}


# ---------------------------------------------------------------------------- harness


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _child(conn, stage, scn, limit, plan, seed=None):
    try:
        before = _rss_mib()
        cpu = time.process_time()
        if stage == "execute+render":  # one simulation for both
            out = st_execute(scn, limit, plan, render=True)
        else:
            out = RUNNERS[stage](scn, limit, plan, **({} if seed is None else {"seed": seed}))
        out.setdefault("cpu", time.process_time() - cpu)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        out.update(peak=peak, grew=max(peak - before, 0.0))
    except Exception as err:  # a stage that fails is reported, the others still run
        out = {"time": None, "note": f"error: {type(err).__name__}: {str(err)[:120]}"}
    conn.send(out)
    conn.close()


def stage_limit(stage: str, limit: float) -> float:
    """A stage's own time limit [s]: ``limit``, but at least FREE_LIMIT_S for the projection
    that makes ``execute-feasible``'s plan, and two limits for ``project-free-warm`` (a cold
    projection, then the warm one, each within ``limit``)."""
    if stage == "execute-feasible":
        return max(limit, FREE_LIMIT_S)
    return 2 * limit if stage == "project-free-warm" else limit


def run_stage(stage, scn, limit, plan, other_limit=150.0, seed=None) -> dict:
    """Run one stage in a forked child; kill a planner at 1.5 x limit + 30 s, any other
    stage at ``other_limit`` [s]. ``seed``: the instance's generator seed, for the stages
    in ``SEEDED``."""
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(send, stage, scn, limit, plan, seed), daemon=True)
    t = time.perf_counter()
    p.start()
    send.close()
    hard = 1.5 * stage_limit(stage, limit) + 30.0 if stage in PLANNING else other_limit
    out = None
    if recv.poll(hard):
        try:
            out = recv.recv()
        except EOFError:
            out = None
    p.join(5.0)
    if p.is_alive():
        p.kill()
        p.join()
    if out is None:
        out = {"time": None, "note": f"killed after {time.perf_counter() - t:.0f} s"
               if time.perf_counter() - t >= hard else f"child died (exit {p.exitcode})"}
    return out


def exponent(t_a, t_b, n_a, n_b):
    if not t_a or not t_b:
        return None
    return math.log(t_b / t_a) / math.log(n_b / n_a)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, nargs="+", default=None, help="sizes (default 16 64 128 256)")
    ap.add_argument("--stages", default=None, help=f"comma-separated, of {','.join(STAGES)} (default: all)")
    ap.add_argument("--limit", type=float, default=None, help="planner time limit [s] (default 10; --quick 5)")
    ap.add_argument("--stage-limit", type=float, default=None,
                    help="hard stop of the other stages [s] (default 150; --quick 60)")
    ap.add_argument("--quick", action="store_true", help="sizes 16 64, no pdm/dm, limit 5 s (about 3 minutes)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help=f"generator seeds of the instances of {', '.join(SEEDED)}: medians over them "
                         "(default: the one instance, seed 5)")
    args = ap.parse_args(argv)
    sizes = args.agents or ([16, 64] if args.quick else [16, 64, 128, 256])
    limit = args.limit or (5.0 if args.quick else 10.0)
    other = args.stage_limit or (60.0 if args.quick else 150.0)
    default = [s for s in STAGES if not (args.quick and s in ("pdm", "dm"))]
    stages = args.stages.split(",") if args.stages else default
    bad = [s for s in stages if s not in STAGES]
    if bad or any(n < 1 for n in sizes):
        ap.error(f"--stages: unknown {', '.join(bad)}" if bad else "--agents: positive integers")
    stages = [s for s in STAGES if s in stages]

    results: dict[int, dict] = {}
    t0 = time.perf_counter()
    for n in sizes:
        t = time.perf_counter()
        scn = instance(n)
        print(f"N={n}: {scn.name}, {scn.n_obstacles} cylinders, side {scn.workspace[1, 0]:.2f} m "
              f"({time.perf_counter() - t:.1f} s to load or generate)", flush=True)
        plan, plan_from = None, None
        results[n] = {}
        pending = {}
        for stage in stages:
            use = plan if plan is not None else scn.straight_line()
            if stage in pending:
                r = pending.pop(stage)
            elif stage == "execute" and "render" in stages:
                r = run_stage("execute+render", scn, limit, use, other)
                sub = r.pop("render", None) or {"time": None, "note": r.get("note", "")}
                pending["render"] = {**sub, **{k: r[k] for k in ("peak", "grew") if k in r}}
            elif stage in SEEDED and args.seeds:
                r = median_row([run_stage(stage, scn, limit, None, other, seed=s) for s in args.seeds], args.seeds)
            else:
                r = run_stage(stage, scn, limit, use if stage in ("execute", "render", "plot") else None, other)
            if stage in ("execute", "render", "plot"):
                r["note"] = f"[{plan_from or 'straight'}] " + r.get("note", "")
            got = r.pop("plan", None)
            if got is not None and plan is None:
                plan, plan_from = got, stage
            results[n][stage] = r
            tt = "-" if r.get("time") is None else f"{r['time']:.3f} s (stage CPU {r['cpu']:.1f} s)"
            mem = "" if "peak" not in r else f", peak {r['peak']:.0f} MiB (+{r['grew']:.0f})"
            print(f"  {stage:20s} {tt}{mem}  {r.get('note', '')}", flush=True)
    total = time.perf_counter() - t0

    a, b = (64, 256) if {64, 256} <= set(sizes) else (sorted(sizes)[-2:] if len(sizes) > 1 else (None, None))
    print(f"\nseconds (s per frame for render) and peak MiB; growth exponent N={a}->{b} of the wall "
          f"time (exp) and of the stage CPU (exp CPU); planner limit {limit:g} s; total {total:.0f} s")
    head = f"{'stage':20s}" + "".join(f"{f'N={n}':>16s}" for n in sizes) + f"{'exp':>7s}{'exp CPU':>9s}"
    print(head)
    for stage in stages:
        cells = []
        for n in sizes:
            r = results[n][stage]
            if r.get("time") is None:
                cells.append(f"{'-':>16s}")
            else:
                flag = {True: "", False: "*"}.get(r.get("feasible"), "")
                cells.append(f"{r['time']:>9.3f}{flag:1s}{r.get('peak', 0):>5.0f}M")
        e = exponent(results[a][stage].get("time"), results[b][stage].get("time"), a, b) if a else None
        ok = a and all(results[x][stage].get("time") is not None for x in (a, b))
        ec = exponent(results[a][stage].get("cpu"), results[b][stage].get("cpu"), a, b) if ok else None
        print(f"{stage:20s}" + "".join(cells) + (f"{e:>7.2f}" if e is not None else f"{'-':>7s}")
              + (f"{ec:>9.2f}" if ec is not None else f"{'-':>9s}"))
    print("* = no feasible plan (see the notes above)")
    counted = [s for s in stages if all("outer" in results[n][s] for n in sizes)]
    if counted:
        print("\nouter iterations (every try of the repair) and CPU per outer iteration [s]"
              + (" (medians)" if args.seeds else "")
              + f"; exponent N={a}->{b}")
        print(f"{'stage':20s}" + "".join(f"{f'N={n}':>16s}" for n in sizes) + f"{'exp it':>8s}{'exp CPU/it':>11s}")
        for stage in counted:
            rs = [results[n][stage] for n in sizes]
            per = [r.get("cpu_per_outer", r["cpu"] / r["outer"] if r.get("outer") else None) for r in rs]
            ra, rb = (results[a][stage], results[b][stage]) if a else ({}, {})
            ei = exponent(ra.get("outer"), rb.get("outer"), a, b) if a else None
            pa, pb = (per[sizes.index(a)], per[sizes.index(b)]) if a else (None, None)
            ep = exponent(pa, pb, a, b) if a else None
            print(f"{stage:20s}" + "".join(f"{r['outer']:>7g} it {p:>6.3f}s" if p else f"{'-':>16s}"
                                          for r, p in zip(rs, per))
                  + (f"{ei:>8.2f}" if ei is not None else f"{'-':>8s}") + (f"{ep:>11.2f}" if ep is not None else f"{'-':>11s}"))
    if args.json:
        from pdmsim.fileio import write_text_atomic

        write_text_atomic(args.json, json.dumps({"limit_s": limit, "total_s": total, "seeds": args.seeds,
                                                  "results": {str(n): r for n, r in results.items()}},
                                                 indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
