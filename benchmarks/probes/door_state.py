"""Where the hand is when x_rise's past query first reads, and which of that state's features its error follows.

x_rise's second executed chunk (steps 8-15, the first whose readout query comes from the past) departs
from MetaWorld's scripted expert in closed loop, but not from the expert's own states
(``probe_door_rollout.py --expert_drives``). So the state at step 8, which the policy's first chunk drives
the arm into, is what differs. This reads ``probe_door_rollout.py --out`` series that log the state (hand
and handle position, the fingers' opening) and asks, on the same env seeds:

1. **How the step-8 state differs from the expert's** on the same seed: the offset per axis (cm) of the
   hand relative to the handle (with the door still shut, the hand's offset), and the fingers' opening.
2. **Where in an expert episode that state belongs**: the frame of the nearest expert state (hand relative
   to handle, cm) over the *other* env seeds' expert episodes. x_rise's past query trains only on frames
   8 and later of each demo, its base query on frames 0-7; a step-8 state whose nearest expert frame is
   below 8 lies where only the base query trained.
3. **Which features the past query's error follows**: with the same weights read from the same step-8
   states by the past's query (``x_rise``) and by the base query (``x_rise_base_query_2``, the option
   ``action_past_from_step=16``), the per-episode difference of chunk 1's distance from the expert
   (``off_expert``, RMS of the executed translation, env units), and its rank correlation (Spearman, 95%
   bootstrap interval over episodes) with each feature. The same weights and the same states (checked:
   the pair is refused if any episode's hand differs at the step), so the difference is the query's, up
   to the policy's sampling (a batch of episodes that ends early in one run shifts the next one's draws).

Series are named ``<policy>_seed<N>.json[.gz]``; ``expert_seed<N>.json[.gz]`` is the ``--expert_drives``
run of the same training seed (its states do not depend on the policy). Seeds found in every policy's
files are pooled (each training seed its own 50 episodes) and also shown one by one. ``--step 16`` reads
the state at another step (and the chunk that starts there).

    .venv/bin/python benchmarks/probes/door_state.py benchmarks/probes/door_rollouts/state \\
        --policies rise x_rise x_rise_sep_aux x_rise_base_query_2 --past x_rise --base x_rise_base_query_2
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import door_chunks  # this folder's (a script's own folder is on sys.path)
import numpy as np

STEP = 8  # the first step of chunk 1 (N = K = 8): the state its actions are chosen in (--step: another)
CHUNK = 8
FEATURES = ("dx_cm", "dy_cm", "dz_cm", "d_cm", "d_gripper", "nearest_expert_frame")


def load(path: Path) -> dict[int, dict]:
    return door_chunks.load(path, series="hand_xyz")


def find(folder: Path, name: str) -> Path | None:
    for suffix in (".json", ".json.gz"):
        if (folder / f"{name}{suffix}").exists():
            return folder / f"{name}{suffix}"
    return None


def relative_approach(expert: dict[int, dict]) -> dict[int, np.ndarray]:
    """Per env seed, the expert's hand minus handle (cm), frames 0 .. the door's onset: (T, 3)."""
    out = {}
    for seed, e in expert.items():
        angle = np.asarray(e["angle_deg"])
        onset = int(np.argmax(angle > 2.0)) if (angle > 2.0).any() else len(angle)
        rel = 100 * (np.asarray(e["hand_xyz"]) - np.asarray(e["handle_xyz"]))
        out[seed] = rel[:onset]
    return out


def nearest_frame(query: np.ndarray, approach: dict[int, np.ndarray], leave_out: int) -> int:
    """The frame index of the expert state nearest to ``query`` (3,), over every episode but ``leave_out``."""
    best, frame = np.inf, -1
    for seed, rel in approach.items():
        if seed == leave_out or len(rel) == 0:
            continue
        d = np.linalg.norm(rel - query, axis=1)
        if d.min() < best:
            best, frame = float(d.min()), int(d.argmin())
    return frame


def step_features(
    run: dict[int, dict], expert: dict[int, dict], approach: dict[int, np.ndarray], step: int = STEP
) -> dict:
    """Per env seed: the state's offsets at ``step`` from the expert's, its nearest expert frame, and the
    error of the chunk that starts there (``chunk_off_expert``)."""
    rows = {}
    for seed, e in run.items():
        if seed not in expert or len(e["hand_xyz"]) <= step + CHUNK:
            continue
        x = expert[seed]
        # the hand relative to the handle (cm), so that a door nudged by one run does not count as a hand offset
        rel = 100 * (np.asarray(e["hand_xyz"][step]) - np.asarray(e["handle_xyz"][step]))
        d = rel - 100 * (np.asarray(x["hand_xyz"][step]) - np.asarray(x["handle_xyz"][step]))
        rows[seed] = {
            "dx_cm": d[0], "dy_cm": d[1], "dz_cm": d[2], "d_cm": float(np.linalg.norm(d)),
            "d_gripper": e["gripper"][step] - x["gripper"][step],
            "nearest_expert_frame": nearest_frame(rel, approach, seed),
            "chunk_off_expert": float(np.mean(e["off_expert"][step : step + CHUNK])),
            "hand_xyz": np.asarray(e["hand_xyz"][step]),
        }  # fmt: skip
    return rows


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Rank correlation; NaN where either side is constant (ranks of ties would be arbitrary)."""
    if np.ptp(a) < 1e-9 or np.ptp(b) < 1e-9:
        return float("nan")
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def correlation(a: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> dict:
    """Spearman's rho with a 95% bootstrap interval over episodes, or a note where ``a`` does not vary."""
    if np.ptp(a) < 1e-9:
        return {"spearman": None, "note": "the same in every episode"}
    idx = rng.integers(0, len(a), size=(2_000, len(a)))
    boot = [spearman(a[i], b[i]) for i in idx]
    interval = [round(float(q), 2) for q in np.nanquantile(boot, [0.025, 0.975])]
    return {"spearman": round(spearman(a, b), 2), "interval": interval}


def describe(rows: list[dict]) -> dict:
    out = {"episodes": len(rows)}
    for k in ("dx_cm", "dy_cm", "dz_cm", "d_cm", "d_gripper"):
        v = np.array([r[k] for r in rows])
        out[k] = {"median": round(float(np.median(v)), 3),
                  "quartiles": [round(float(q), 3) for q in np.quantile(v, [0.25, 0.75])]}  # fmt: skip
    frames = np.array([r["nearest_expert_frame"] for r in rows])
    out["nearest_expert_frame"] = {
        "median": float(np.median(frames)),
        "below_8": f"{int((frames < 8).sum())} of {len(frames)}",
    }
    out["chunk_off_expert_mean"] = round(float(np.mean([r["chunk_off_expert"] for r in rows])), 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "folder", type=Path, help="the probe_door_rollout.py --out series, <policy>_seed<N>.json[.gz]"
    )
    ap.add_argument("--policies", nargs="+", required=True)
    ap.add_argument("--past", help="the policy whose chunk 1 reads the past's query")
    ap.add_argument("--base", help="the same weights with chunk 1 read by the base query")
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--step", type=int, default=STEP, help="the state at this step (and the chunk from it)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)

    per_seed: dict[int, dict[str, dict]] = {}
    for s in args.seeds:
        files = {p: find(args.folder, f"{p}_seed{s}") for p in [*args.policies, "expert"]}
        if any(f is None for f in files.values()):
            print(json.dumps({"seed": s, "skipped": [p for p, f in files.items() if f is None]}))
            continue
        expert = load(files.pop("expert"))
        approach = relative_approach(expert)
        per_seed[s] = {p: step_features(load(f), expert, approach, args.step) for p, f in files.items()}
        # the expert's own step-8 states against the other episodes: what "in distribution" looks like
        own = [{"rel": 100 * (np.asarray(e["hand_xyz"][args.step]) - np.asarray(e["handle_xyz"][args.step])), "seed": k}
               for k, e in expert.items()]  # fmt: skip
        frames = np.array([nearest_frame(o["rel"], approach, o["seed"]) for o in own])
        print(
            json.dumps(
                {
                    "seed": s,
                    "policy": "expert",
                    "nearest_expert_frame": {
                        "median": float(np.median(frames)),
                        "below_8": f"{int((frames < 8).sum())} of {len(frames)}",
                    },
                }
            )
        )

    if not per_seed:
        raise SystemExit("no training seed has every series")
    pooled = {p: [] for p in args.policies}
    for s, runs in per_seed.items():
        for p, rows in runs.items():
            print(json.dumps({"seed": s, "policy": p, **describe(list(rows.values()))}))
            pooled[p] += [rows[k] | {"seed": s, "env_seed": k} for k in sorted(rows)]
    for p in args.policies:
        print(json.dumps({"seeds": sorted(per_seed), "policy": p, **describe(pooled[p])}))

    # does each policy's own chunk-1 error follow the step-8 state's features?
    for p in args.policies:
        err = np.array([r["chunk_off_expert"] for r in pooled[p]])
        corr = {}
        for k in FEATURES:
            v = np.array([abs(r[k]) if k != "nearest_expert_frame" else r[k] for r in pooled[p]], dtype=float)
            corr[k if k == "nearest_expert_frame" else f"|{k}|"] = correlation(v, err, rng)
        print(json.dumps({"policy": p, "chunk_off_expert_vs": corr}))

    if args.past and args.base:
        past = {(r["seed"], r["env_seed"]): r for r in pooled[args.past]}
        base = {(r["seed"], r["env_seed"]): r for r in pooled[args.base]}
        keys = sorted(set(past) & set(base))
        moved = [k for k in keys if not np.allclose(past[k]["hand_xyz"], base[k]["hand_xyz"], atol=1e-6)]
        if moved:
            raise SystemExit(
                f"{len(moved)} episodes start chunk 1 from another state in the two runs: not paired"
            )
        diff = np.array([past[k]["chunk_off_expert"] - base[k]["chunk_off_expert"] for k in keys])
        boot = rng.choice(diff, size=(10_000, len(diff))).mean(axis=1)
        out = {"past_minus_base_chunk_off_expert": {
            "mean": round(float(diff.mean()), 3),
            "interval": [round(float(q), 3) for q in np.quantile(boot, [0.025, 0.975])],
            "further_in": f"{int((diff > 0).sum())} of {len(diff)}"}}  # fmt: skip
        for k in FEATURES:
            for signed in (False, True):
                if k in ("d_cm", "nearest_expert_frame") and signed:
                    continue
                v = np.array([past[q][k] if (signed or k == "nearest_expert_frame") else abs(past[q][k])
                              for q in keys], dtype=float)  # fmt: skip
                name = k if (signed or k == "nearest_expert_frame") else f"|{k}|"
                out[name] = correlation(v, diff, rng)
        print(json.dumps({"paired": f"{args.past} - {args.base}", "episodes": len(keys), **out}))


if __name__ == "__main__":
    main()
