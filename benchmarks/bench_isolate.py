"""Accuracy and cost of isolation / identification (collide.isolate), printed as tables.

Run: python benchmarks/bench_isolate.py [--seeds N] [--quick] [--markdown]

1. ray casting: numpy Möller–Trumbore vs trimesh + embreex (time, agreement).
2. ideal static cases (mu = tau_ext = J_c^T f exactly): points sampled on each link's mesh.
3. simulated logs (collide.simulate, moving robot, 30 N ramp-hold-release push 0.4-0.7 s, and
   a 40 ms 40 N half-sine impact), momentum observer K_O = 50, per link and per effect
   (ideal, each VII-B effect of the "realistic" preset alone, all of them). The event window
   is the ground-truth contact interval and the link the true one ("oracle"), so the
   numbers are those of isolate alone; the "pipeline" table uses detect_events' i_c and window
   with thresholds (eq. 54) from a contact-free run of the same motion and effects.
4. real data (../shared/datasets/franka-tactile, skipped when absent): tau_ext = g(q) - tau_J.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
from rich.console import Console
from rich.table import Table

from collide.detect import Thresholds, detect_events
from collide.isolate import estimate_contact, estimate_event
from collide.isolate.meshes import intersect_lines, intersect_lines_embree, link_surface
from collide.monitors import MonitorSettings, get_monitor
from collide.robot import RobotModel, load_robot
from collide.simulate import ContactSpec, Effects, Scenario, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mdtable import markdown

DATA = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "franka-tactile"
K_O = 50.0
MARKDOWN = False  # --markdown: print the tables as the docs hold them


def show(console: Console, table: Table) -> None:
    """Print a table: rich, or markdown (mdtable) with --markdown."""
    if MARKDOWN:
        print(markdown(table) + "\n", flush=True)
    else:
        console.print(table)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def bench_rays(console: Console, robot: RobotModel) -> None:
    surface = link_surface(robot, 7)
    rng = np.random.default_rng(0)
    center = surface.vertices.mean(axis=0)
    table = Table(title=f"ray casting, link 7 surface ({surface.triangles.shape[0]} triangles)")
    for col in ("lines", "Möller–Trumbore \\[ms]", "embree \\[ms]", "same hit counts", "max |dt| \\[m]"):
        table.add_column(col, justify="right")
    for b in (1, 300):
        p = center + rng.normal(scale=0.05, size=(b, 3))
        d = rng.normal(size=(b, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        intersect_lines_embree(surface, p, d)  # build the BVH once
        times = []
        for fn in (intersect_lines, intersect_lines_embree):
            t0 = time.perf_counter()
            for _ in range(20):
                fn(surface, p, d)
            times.append((time.perf_counter() - t0) / 20 * 1e3)
        a, e = intersect_lines(surface, p, d), intersect_lines_embree(surface, p, d)
        same = bool(np.array_equal(a.count, e.count))
        w = min(a.t.shape[1], e.t.shape[1])
        dt = float(np.nanmax(np.abs(a.t[:, :w] - e.t[:, :w]))) if np.isfinite(a.t).any() else 0.0
        table.add_row(str(b), f"{times[0]:.3f}", f"{times[1]:.3f}", str(same), f"{dt:.1e}")
    show(console, table)


def bench_ideal_static(console: Console, robot: RobotModel, count: int) -> None:
    m, d = robot.model, robot.data
    rng = np.random.default_rng(1)
    table = Table(title="ideal static: mu = J_c^T f exactly (random q, surface point, force into the surface)")
    for col in ("link", "cases", "rank 6", "located", "point err max \\[m]", "force err max \\[N]", "ms/estimate"):
        table.add_column(col, justify="right")
    for link in range(1, robot.n + 1):
        surface = link_surface(robot, link)
        pts, normals = surface.sample(count, seed=link)
        jid = m.frames[robot.link_frame_id(link)].parentJoint
        n_ok = n_rank = 0
        pe, fe, cost = [], [], []
        used = 0
        for p, nrm in zip(pts, normals):
            q = rng.uniform(robot.lower_limit, robot.upper_limit)
            hits = intersect_lines(surface, p[None], -nrm[None])
            t = hits.t[0][np.isfinite(hits.t[0])]
            if t.size == 0 or abs(t.min()) > 1e-9:
                continue  # point hidden inside another merged part
            used += 1
            pin.computeJointJacobians(m, d, q)
            pin.updateFramePlacements(m, d)
            oMi = d.oMi[jid]
            pw = oMi.act(p)
            f = rng.uniform(10, 60) * (oMi.rotation @ -nrm)
            J = pin.getFrameJacobian(m, d, robot.link_frame_id(link), pin.LOCAL_WORLD_ALIGNED)
            o = d.oMf[robot.link_frame_id(link)].translation
            mu = (J[:3] - pin.skew(pw - o) @ J[3:]).T @ f
            t0 = time.perf_counter()
            est = estimate_contact(robot, q, mu, link)
            cost.append(time.perf_counter() - t0)
            n_rank += est.jacobian_rank == 6
            if est.contact_point_world_m is not None:
                n_ok += 1
                pe.append(np.linalg.norm(est.contact_point_world_m - pw))
                fe.append(np.linalg.norm(est.force_world_n - f))
        table.add_row(
            str(link),
            str(used),
            str(n_rank),
            str(n_ok),
            f"{max(pe):.1e}" if pe else "-",
            f"{max(fe):.1e}" if fe else "-",
            f"{np.median(cost) * 1e3:.2f}",
        )
    show(console, table)


def _scenario(link: int, effects: Effects, profile: str) -> Scenario:
    if profile == "impact":
        spec = ContactSpec(link=link, peak_force_n=40.0, t_start_s=0.5, duration_s=0.04, profile="half-sine")
    else:
        spec = ContactSpec(link=link, peak_force_n=30.0, t_start_s=0.4, duration_s=0.3)
    return Scenario(name=f"bench-l{link}", duration_s=1.0, contacts=(spec,), effects=effects)


def _row(errs: list[tuple[float, ...]]) -> list[str]:
    if not errs:
        return ["0", "-", "-", "-", "-", "-", "-", "-", "-"]
    arr = np.array(errs, dtype=np.float64)
    peak = arr[np.isfinite(arr[:, 4]), 4]
    comp = arr[np.isfinite(arr[:, 5]), 5]
    located = np.isfinite(arr[:, 0])
    pt = arr[located, 0] * 1e3
    ang = arr[np.isfinite(arr[:, 1]), 1]
    mag = arr[np.isfinite(arr[:, 2]), 2]
    return [
        str(len(errs)),
        f"{located.mean() * 100:.0f}%",
        f"{np.median(pt):.1f}" if pt.size else "-",
        f"{np.percentile(pt, 90):.1f}" if pt.size else "-",
        f"{np.median(ang):.2f}" if ang.size else "-",
        f"{np.median(mag):.1f}" if mag.size else "-",
        f"{np.median(arr[:, 3]):.2f}",
        f"{np.median(peak):.2f}" if peak.size else "-",
        f"{np.median(comp):.2f}" if comp.size else "-",
    ]


def _score(ev, gt, t_s: np.ndarray) -> tuple[float, ...]:  # type: ignore[no-untyped-def]
    """Point error in the link frame [m], force direction error [deg], |F| error [%] against
    the true force averaged over the same samples as the settled estimate, confidence, and the
    event's peak |F| (plain and lag-compensated) over the true peak."""
    est = ev.settled
    f_true = np.asarray(gt.force_world_n)
    spec = ContactSpec(t_start_s=gt.t_start_s, duration_s=gt.t_end_s - gt.t_start_s, profile=gt.profile)
    scale = float(np.mean(spec.profile_at(t_s[ev.window[0] : ev.window[1] + 1])))
    pe = (
        float(np.linalg.norm(est.contact_point_link_m - np.asarray(gt.point_link_m)))
        if est.contact_point_link_m is not None
        else math.nan
    )
    if est.force_world_n is not None:
        ae = angle_deg(est.force_world_n, f_true)
        # a window after the contact (the residual's decay) has no true force to compare with
        me = (
            abs(np.linalg.norm(est.force_world_n) / (scale * np.linalg.norm(f_true)) - 1.0) * 100
            if scale > 0.05
            else math.nan
        )
    else:
        ae = me = math.nan
    peak_ratio = ev.peak_force_n / float(np.linalg.norm(f_true))
    comp_ratio = ev.peak_force_lag_compensated_n / float(np.linalg.norm(f_true))
    return pe, ae, me, est.confidence, peak_ratio, comp_ratio


def bench_simulated(console: Console, robot: RobotModel, seeds: int, quick: bool) -> None:
    realistic = Effects.realistic()
    effect_sets: list[tuple[str, Effects]] = [("ideal", Effects())]
    if not quick:
        effect_sets += [(name, realistic.only(name)) for name in realistic.active]
    effect_sets.append(("realistic", realistic))
    links = (4, 5, 6, 7)
    settings = MonitorSettings(k_o=K_O)
    monitor = get_monitor("momentum")
    headers = (
        "effect",
        "profile",
        "link",
        "cases",
        "located",
        "point err med \\[mm]",
        "p90 \\[mm]",
        "force dir err med \\[deg]",
        "|F| err med \\[%]",
        "conf med",
        "peak |F| / true",
        "lag-comp. peak / true",
    )
    oracle = Table(title=f"simulated logs, oracle event window and link, momentum observer K_O={K_O:g}")
    pipe = Table(
        title="simulated logs, pipeline: detect_events (thresholds eq. 54 from a contact-free run "
        "of the same motion: max|mu| + 0.2 Nm) -> i_c, window"
    )
    for t in (oracle, pipe):
        for col in headers:
            t.add_column(col, justify="right")
    pipe.add_column("i_c correct", justify="right")
    for eff_name, eff in effect_sets:
        free = simulate(replace(_scenario(7, eff, "push"), contacts=()), seed=100).recording
        mu_free = monitor.run(free, robot, settings).residual
        calibrated = Thresholds(values=np.abs(mu_free).max(axis=0) + 0.2, source="contact-free run")
        profiles = ("push", "impact") if eff_name in ("ideal", "realistic") else ("push",)
        for profile in profiles:
            for link in links:
                if eff_name not in ("ideal", "realistic") and link < 6:
                    continue
                o_errs, p_errs, correct = [], [], 0
                for seed in range(seeds):
                    rec = simulate(_scenario(link, eff, profile), seed=seed).recording
                    gt = rec.ground_truth.contacts[0]
                    mu = monitor.run(rec, robot, settings).residual
                    dt = rec.dt_s
                    i0 = int(round(gt.t_start_s / dt))
                    i1 = int(round(gt.t_end_s / dt))
                    ev = estimate_event(robot, rec["q"], mu, rec.t_s, i0, i1, link, K_O)
                    o_errs.append(_score(ev, gt, rec.t_s))
                    events = [
                        e
                        for e in detect_events(rec.t_s, mu, calibrated)
                        if e.i_end >= i0 and e.i_detect <= i1 + int(0.1 / dt)
                    ]
                    if events and events[0].link_index >= 1:
                        e = events[0]
                        correct += e.link_index == link
                        pev = estimate_event(robot, rec["q"], mu, rec.t_s, e.i_detect, e.i_end, e.link_index, K_O)
                        sc = _score(pev, gt, rec.t_s)
                        p_errs.append(sc if e.link_index == link else (math.nan,) + sc[1:])
                oracle.add_row(eff_name, profile, str(link), *_row(o_errs))
                if eff_name in ("ideal", "realistic"):
                    pipe.add_row(eff_name, profile, str(link), *_row(p_errs), f"{correct}/{seeds}")
    show(console, oracle)
    show(console, pipe)


def franka_tactile(path: Path, robot: RobotModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return (t_s (N,), q (N, 7), tau_ext (N, 7) = g(q) - tau_J minus its rest median, label (N,))."""
    a = np.genfromtxt(path, delimiter=",", names=True)
    a = a[np.argsort(a["time"], kind="stable")]
    a = a[np.concatenate([[True], np.diff(a["time"]) > 0])]
    q = np.stack([a[f"q{i}"] for i in range(7)], axis=1)
    tau_j = np.stack([a[f"tau_J{i}"] for i in range(7)], axis=1)
    label = a["label"].astype(np.int64)
    tau_ext = robot.gravity(q) - tau_j  # eq. 16 at rest
    tau_ext -= np.median(tau_ext[label == 0], axis=0)
    return a["time"] - a["time"][0], q, tau_ext, label


def bench_real(console: Console, robot: RobotModel) -> None:
    if not DATA.is_dir():
        console.print(f"[yellow]real data skipped: {DATA} not found[/yellow]")
        return
    table = Table(
        title="franka-tactile (real Panda at rest, tau_ext = g(q) - tau_J), touches = detected events overlapping label==1"
    )
    for col in (
        "file",
        "touches",
        "events",
        "i_c counts",
        "rank-6 events",
        "line hits mesh",
        "|F| med \\[N]",
        "|F| range \\[N]",
        "conf med (rank 6)",
        "rank<6: |f| lower bound med \\[N]",
        "rank<6: ambiguity med \\[cm]",
    ):
        table.add_column(col, justify="right")
    for path in sorted(DATA.glob("*.csv")):
        t, q, mu, label = franka_tactile(path, robot)
        rest = mu[label == 0]
        thr = Thresholds(values=np.maximum(5.0 * rest.std(axis=0), 0.3), source="5 sigma of label==0")
        events = [e for e in detect_events(t, mu, thr) if label[e.i_detect : e.i_end + 1].any()]
        edges = np.diff(np.concatenate([[0], label, [0]]))
        touches = int((edges == 1).sum())
        ic = [e.link_index for e in events]
        forces, hits, conf, full, lower, amb = [], 0, [], 0, [], []
        for e in events:
            est = estimate_event(robot, q, mu, t, e.i_detect, e.i_end, e.link_index, k_o=1e6).settled
            if est.jacobian_rank == 6:
                full += 1
                conf.append(est.confidence)
                hits += est.miss_distance_m == 0.0
                if est.force_world_n is not None:
                    forces.append(float(np.linalg.norm(est.force_world_n)))
            elif est.force_range_n is not None:
                lower.append(est.force_range_n[0])
                amb.append(est.ambiguity_m * 100)
        counts = ", ".join(f"{k}:{ic.count(k)}" for k in sorted(set(ic)))
        table.add_row(
            path.stem,
            str(touches),
            str(len(events)),
            counts,
            str(full),
            f"{hits}/{full}",
            f"{np.median(forces):.1f}" if forces else "-",
            f"{min(forces):.1f}-{max(forces):.1f}" if forces else "-",
            f"{np.median(conf):.2f}" if conf else "-",
            f"{np.median(lower):.1f}" if lower else "-",
            f"{np.median(amb):.0f}" if amb else "-",
        )
    show(console, table)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--quick", action="store_true", help="ideal and realistic only")
    parser.add_argument("--markdown", action="store_true", help="print the tables in markdown (for docs/isolation.md)")
    args = parser.parse_args()
    global MARKDOWN
    MARKDOWN = args.markdown
    console = Console(width=200)
    robot = load_robot("panda")
    t0 = time.perf_counter()
    bench_rays(console, robot)
    bench_ideal_static(console, robot, 60)
    bench_simulated(console, robot, args.seeds, args.quick)
    bench_real(console, robot)
    console.print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
