"""Identification targets (issue 22): the figures of docs/identification.md, in one run:

    .venv/bin/python -m bench.identify_targets          # both sections, about 6 minutes here
    .venv/bin/python -m bench.identify_targets learning # one of them: fit, learning

Each case runs two passes (0 and 1, before the disturbance's onset at pass 5) of the PD law from
the model's inverse dynamics on an emulated plant whose masses are 0.8-1.3x and friction 1.5-2x
the model's (`[plant.scenario] mass_scale`, `[plant.friction]`), then fits the model's masses and
friction from the two passes' stored signals (railc_hil/app/identify.py, as `railc-hil identify`).
References: the paper's sinusoid and a rest-to-rest step (each joint steps and dwells, `kind =
"step"`), at 1 ms and 10 ms; measurement exact or with 1e-5 encoder noise and the velocity as
the difference of the noisy positions. Target: masses within 3 %, friction within 10 %.
Last: the fit from two passes with the disturbance on (passes 5 and 6), which the model lacks,
and from those with passes 0 and 1 (each pass's equations weighted by how well the model fits them).

Section ``learning``: noilc from the inverse dynamics with `[learning] model = "nominal"` and
`"identified"` on plants lighter and heavier than the model (mass_scale uniform), per-pass max
|e_j|: configs/sim.toml (1 ms, 16 passes) and configs/paper-10ms.toml (10 ms, 30 passes).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core, before numpy loads
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from bench.learning_targets import CONFIGS, variant  # noqa: E402
from railc_hil.app.assemble import make_arm, make_friction, make_law, make_reference, make_session  # noqa: E402  # noqa: E402
from railc_hil.app.config import Config  # noqa: E402
from railc_hil.app.identify import fit_model  # noqa: E402
from railc_hil.app.refit import learning_hook, model_refit  # noqa: E402
from railc_hil.model.identification import MeasuredPass, nominal_values  # noqa: E402

# (mass scale, friction scale) of each plant: two by hand at the ends of the ranges, two drawn
PLANTS = [((0.8, 1.3, 1.1), (1.5, 2.0, 1.75)), ((1.3, 0.8, 0.9), (2.0, 1.5, 1.5))]
_draws = np.random.default_rng(22)
PLANTS += [(tuple(round(float(x), 3) for x in _draws.uniform(0.8, 1.3, 3)),
            tuple(round(float(x), 3) for x in _draws.uniform(1.5, 2.0, 3))) for _ in range(2)]
STEP = {"reference": {"kind": "step", "amplitude": [1.0, 0.5, 0.3], "period": 3.0, "rise_time": 0.75}}
NOISE = {"plant.scenario.position_noise": 1e-5, "plant.scenario.velocity_from_position": True,
         "plant.scenario.seed": 7}


def plant_config(base: str, masses, friction, **updates) -> Config:
    config = variant(CONFIGS / base, **{"learning.law": "pd", "learning.initial": "inverse-dynamics",
                                        "output.plots": False})
    data = config.model_dump()
    model = data["model"]["friction"]
    data["plant"] = data.get("plant") or {}
    data["plant"]["friction"] = {"enabled": True, "viscous": [v * s for v, s in zip(model["viscous"], friction)],
                                 "coulomb": [c * s for c, s in zip(model["coulomb"], friction)]}
    data["plant"].setdefault("scenario", {})["mass_scale"] = list(masses)
    for key, value in updates.items():
        if key == "reference":
            data["reference"] = value
            continue
        node = data
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return Config.model_validate(data)


def passes_of(config: Config, passes: list[int]) -> list[MeasuredPass]:
    """The measured signals of the given passes of a run of ``config`` (in process, no store)."""
    reference = make_reference(config)
    kept: dict[int, MeasuredPass] = {}

    def on_pass(summary, signals) -> None:
        if summary.iteration in passes:
            kept[summary.iteration] = MeasuredPass(signals.q, signals.applied, reference.sample_time)

    make_session(config, reference, make_law(config, reference.n_samples, reference=reference),
                 on_pass=on_pass).run(max(passes) + 1)
    return [kept[i] for i in passes]


def truth(config: Config, masses, friction) -> np.ndarray:
    nominal = nominal_values(make_arm(config), make_friction(config))
    n = len(masses)
    return nominal * np.concatenate([masses, friction, friction]) if n == 3 else nominal


def case(name: str, config: Config, masses, friction, passes=(0, 1)) -> np.ndarray:
    started = time.perf_counter()
    measured = passes_of(config, list(passes))
    fit = fit_model(config, measured)
    exact = truth(config, masses, friction)
    err = fit.values / exact - 1
    z = (fit.values - exact) / fit.std_errors
    m = 3
    mass_err, friction_err = np.nanmax(np.abs(err[:m])), np.nanmax(np.abs(err[m:]))
    left_out = [n for n, ok in zip(fit.names, fit.identified) if not ok]
    print(f"{name:<44} masses {100 * mass_err:6.3f} %  friction {100 * friction_err:6.3f} %  "
          f"max |error| / std error {np.nanmax(np.abs(z)):6.1f}  equations {fit.equations:4d} "
          f"{'left out ' + ', '.join(left_out) if left_out else ''} ({time.perf_counter() - started:.1f} s)")
    print(f"{'':<44} per parameter, %: " + " ".join(f"{n}={100 * e:+.3f}" for n, e in zip(fit.names, err)))
    return np.abs(err)


def learning() -> None:
    """nominal against identified, per pass."""
    shown = (0, 1, 2, 4, 5, 6, 8, 10, 12, 15, 20, 25, 29)
    for base, passes, scales in (("sim.toml", 16, (0.7, 1.4)), ("paper-10ms.toml", 30, (0.7, 0.8, 1.4))):
        for scale in scales:
            rows = {}
            for model in ("nominal", "identified"):
                config = variant(CONFIGS / base, **{"learning.law": "noilc", "learning.initial": "inverse-dynamics",
                                                    "learning.model": model, "output.plots": False,
                                                    "plant.scenario.mass_scale": [scale] * 3})
                reference = make_reference(config)
                law = make_law(config, reference.n_samples, reference=reference)
                hook = learning_hook(model_refit(config, reference), law, None)
                started = time.perf_counter()
                summaries = make_session(config, reference, law, on_learned=hook).run(passes)
                rows[model] = [s.max_abs_error for s in summaries]
                print(f"{base} mass_scale {scale} {model}: {len(summaries)} passes, "
                      f"{summaries[-1].status}, {time.perf_counter() - started:.1f} s")
            print(f"  {'pass':>4}  {'nominal':<30}  identified")
            for i in shown:
                if i < passes:
                    cells = ["  ".join(f"{x:.2e}" if x is not None else "   -    " for x in rows[m][i])
                             if i < len(rows[m]) else "" for m in ("nominal", "identified")]
                    print(f"  {i:>4}  {cells[0]:<30}  {cells[1]}")


def fits() -> None:
    worst: dict[tuple[str, ...], np.ndarray] = {}
    names: tuple[str, ...] = ()
    for base, rate in (("sim.toml", "1 ms"), ("paper-10ms.toml", "10 ms")):
        for reference, ref_name in (({}, "sinusoid"), (STEP, "rest-to-rest")):
            for noise, noise_name in (({}, "exact"), (NOISE, "1e-5 noise")):
                for masses, friction in PLANTS:
                    label = f"{rate} {ref_name} {noise_name} m x{masses} f x{friction}"
                    config = plant_config(base, masses, friction, **reference, **noise)
                    key = (rate, ref_name, noise_name)
                    worst[key] = np.fmax(worst.get(key, 0.0), case(label, config, masses, friction))
                    names = names or (*make_arm(config).identifiable, "viscous", "coulomb")
    masses, friction = PLANTS[0]
    for passes in ((5, 6), (0, 1, 5, 6)):
        case(f"1 ms sinusoid exact, passes {passes} (from 5 disturbed)", plant_config("sim.toml", masses, friction),
             masses, friction, passes=passes)
    print("\nworst |error| over the plants, %, per mass and over each friction coefficient's joints "
          "(target: masses 3 %, friction 10 %):")
    print(f"  {'':<28} " + " ".join(f"{n:>9}" for n in names))
    for key, err in worst.items():
        m = len(names) - 2
        n = (len(err) - m) // 2
        cells = [*err[:m], np.nanmax(err[m : m + n]), np.nanmax(err[m + n :])]
        print(f"  {' '.join(key):<28} " + " ".join(f"{100 * e:9.3f}" for e in cells))


SECTIONS = {"fit": fits, "learning": learning}

if __name__ == "__main__":
    for section in sys.argv[1:] or SECTIONS:
        SECTIONS[section]()
