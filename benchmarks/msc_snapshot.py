"""Save or compare MSC solve results bit for bit (a guard for kernel refactors).

Usage::

    python benchmarks/msc_snapshot.py save SNAP.npz      # before a change
    python benchmarks/msc_snapshot.py compare SNAP.npz   # after: np.array_equal on every array

Cases: every lattice of :data:`craniosim.lattices.BENCHMARKS` plus ``figure7`` (pull and
push), the face with ``anchor=False`` and with ``sweeps=3``, a face mouth-opening
animation, and the 6 mm mandibular setback on the phantom model (and on
``vhf_head_ct.nrrd`` when ``--vhf`` is given). Compared: positions, displacement, level,
strain, violated, steps, sweeps. Where :func:`craniosim.msc.solve` has a ``law`` argument
every case runs with each law of ``--law`` (default: both): the paper's law under the case's
plain name (the law the first snapshots were taken with, so they still compare), the
consistent law as ``NAME@consistent``.

The boundary conditions (driven, targets, constrained) are saved with the results and
``compare`` replays the saved ones, so a changed surgery rule (which nodes are driven or
fixed) does not hide whether the solver changed; cases whose current inputs differ from
the saved ones are named. Each model plan is also solved as ``simulate`` solves it
(``NAME+bodies``, consistent law: :func:`craniosim.engine.msc_boundary`'s bodies as
``groups``, the mouth opening with its rotations; rules 4-6). ``--rotations`` adds the model mouth openings solved with the
consistent law and each driven node's rotation (``NAME@consistent+rot``; save those with
a branch that has ``rotations=``).
"""

from __future__ import annotations

import argparse
import inspect
import sys
from pathlib import Path

import numpy as np

FIELDS = ("positions", "displacement", "level", "strain", "violated", "steps", "sweeps")




def _law_kw(fn, law: str) -> dict:
    return {"law": law} if "law" in inspect.signature(fn).parameters else {}


def _key(name: str, law: str) -> str:
    if name.endswith("+rot"):
        return f"{name[:-4]}@{law}+rot"
    return name if law == "paper" else f"{name}@{law}"


def cases(vhf: bool, rotations: bool = False):
    """Yield (name, lattice, driven, targets, constrained, solve kwargs)."""
    from craniosim.bench import lattices

    for name in ("figure7",) + tuple(lattices.BENCHMARKS):
        ex = lattices.example(name)
        yield name, ex.lattice, ex.driven, ex.targets, ex.constrained, {}
        if name == "face":
            yield "face_noanchor", ex.lattice, ex.driven, ex.targets, ex.constrained, {"anchor": False}
            yield "face_sweeps3", ex.lattice, ex.driven, ex.targets, ex.constrained, {"sweeps": 3}
            yield "face_alpha09", ex.lattice.with_materials(alpha=0.9), ex.driven, ex.targets, ex.constrained, {}
            frames = lattices.mouth_opening_frames(ex, [5.0, 10.0, 15.0])
            yield "face_animate", ex.lattice, ex.driven, frames, ex.constrained, {"animate": True}
    push = lattices.figure7(move=(-0.6, 0.0, 0.0))
    yield "figure7_push", push.lattice, push.driven, push.targets, push.constrained, {}
    pull = lattices.figure7(move=(6.0, 0.0, 0.0))
    yield "figure7_overpull", pull.lattice, pull.driven, pull.targets, pull.constrained, {}
    from craniosim.engine import model_lattice, msc_boundary
    from craniosim.phantom import make_phantom
    from craniosim.pipeline import build_model
    from craniosim.plan import preset
    from craniosim.surgery import surgery_setup

    vols = [("phantom", make_phantom().volume)]
    if vhf:
        from craniosim.volume import load_ct

        data = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "vhf_head_ct.nrrd"
        vols.append(("vhf", load_ct(str(data))))
    for vname, vol in vols:
        model = build_model(vol)
        lat = model_lattice(model)
        for plan_name, amount in (("setback", 6.0), ("mouth_opening", 15.0)):
            bc = surgery_setup(model, preset(plan_name, amount), force=True)
            yield f"{vname}_{plan_name}", lat, bc.driven, bc.targets, bc.constrained, {}
            if rotations and plan_name == "mouth_opening":
                rot = bc.rotations(bc.driven)
                yield (f"{vname}_{plan_name}+rot", lat, bc.driven, bc.targets, bc.constrained,
                       {"rotations": rot})
            # as simulate solves it (engine.msc_solve_setup): every segment but the skull a
            # body (rules 5 and 6), the mouth opening with its rotations (rule 4)
            turn = bc.rotations(bc.driven) if plan_name == "mouth_opening" else None
            d5, t5, c5, g5, r5 = msc_boundary(bc.driven, bc.targets, bc.constrained, bc.bodies,
                                              lat.positions, turn)
            kw5 = {"groups": g5} if r5 is None else {"groups": g5, "rotations": r5}
            yield f"{vname}_{plan_name}+bodies", lat, d5, t5, c5, kw5


def run(name, lat, d, t, c, kw, law: str = "paper") -> dict:
    from craniosim import msc

    kw = dict(kw)
    if kw.pop("animate", False):
        return {"positions": msc.animate(lat, d, t, c, **kw, **_law_kw(msc.animate, law))}
    res = msc.solve(lat, d, t, c, **kw, **_law_kw(msc.solve, law))
    return {f: np.asarray(getattr(res, f)) for f in FIELDS}


def _poison_displacements() -> None:
    """``--nan-disp``: every kernel run (solve and animate frames) starts from a NaN-filled
    displacement array, so a result that reads one no step wrote differs from the snapshot
    (msc's start resets only the levels)."""
    from craniosim import msc

    run = msc._run

    def poisoned(lattice, d, t, c, sweeps, anchor, law, disp, *args, **kwargs):
        disp.fill(np.nan)
        return run(lattice, d, t, c, sweeps, anchor, law, disp, *args, **kwargs)

    msc._run = poisoned


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("save", "compare"))
    ap.add_argument("path")
    ap.add_argument("--vhf", action="store_true", help="also the vhf_head_ct.nrrd setback")
    ap.add_argument("--rotations", action="store_true",
                    help="also the model mouth openings with rotations (consistent law)")
    ap.add_argument("--law", choices=("paper", "consistent", "both"), default="both",
                    help="the law(s) to solve with (default both)")
    ap.add_argument("--nan-disp", action="store_true",
                    help="fill the kernel's displacement array with NaN before every solve (a "
                         "read of a displacement no step wrote then shows as a difference)")
    args = ap.parse_args(argv)
    if args.nan_disp:
        _poison_displacements()
    laws = ("paper", "consistent") if args.law == "both" else (args.law,)
    out: dict[str, np.ndarray] = {}
    ref = np.load(args.path) if args.mode == "compare" else None
    replayed = []
    for name, lat, d, t, c, kw in cases(args.vhf, args.rotations):
        case_laws = ("consistent",) if "rotations" in kw or "groups" in kw else laws
        for law in case_laws:
            key = _key(name, law)
            dd, tt, cc = d, t, c
            if ref is not None and f"{key}/in_driven" in ref.files:
                dd, tt, cc = (ref[f"{key}/in_driven"], ref[f"{key}/in_targets"],
                              ref[f"{key}/in_constrained"])
                same = (np.array_equal(dd, np.asarray(d)) and np.array_equal(tt, np.asarray(t))
                        and np.array_equal(cc, np.asarray(c)))
                if not same:
                    replayed.append(key)
                if "rotations" in kw and f"{key}/in_rotations" in ref.files:
                    kw = dict(kw, rotations=ref[f"{key}/in_rotations"])
                if "groups" in kw and f"{key}/in_groups" in ref.files:
                    kw = dict(kw, groups=ref[f"{key}/in_groups"])
            for f, v in run(name, lat, dd, tt, cc, kw, law).items():
                out[f"{key}/{f}"] = v
            # the inputs too, so a changed pipeline is told apart from a changed solver
            out[f"{key}/in_positions"] = lat.positions
            out[f"{key}/in_targets"] = np.asarray(tt)
            out[f"{key}/in_driven"] = np.asarray(dd)
            out[f"{key}/in_constrained"] = np.asarray(cc)
            if "rotations" in kw:
                out[f"{key}/in_rotations"] = np.asarray(kw["rotations"])
            if "groups" in kw:
                out[f"{key}/in_groups"] = np.asarray(kw["groups"])
        print(f"{name}: {lat.n_nodes} nodes, {lat.n_springs} springs", flush=True)
    for key in replayed:
        print(f"inputs replayed from the snapshot (today's surgery setup differs): {key}")
    if args.mode == "save":
        np.savez_compressed(args.path, **out)
        print(f"saved {len(out)} arrays to {args.path}")
        return 0
    run_cases = {k.split("/")[0] for k in out}
    checked = [k for k in ref.files if k.split("/")[0] in run_cases]
    bad = [k for k in checked if k not in out or not np.array_equal(ref[k], out[k])]
    missing = [k for k in out if k not in ref.files]
    for k in bad:
        print(f"DIFFERENT: {k}")
    print(f"compared {len(checked)} arrays: {len(checked) - len(bad)} bit-identical, "
          f"{len(bad)} different, {len(missing)} not in the snapshot, "
          f"{len(ref.files) - len(checked)} in the snapshot but not run")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
