"""Report section of the linearization accuracy (V13) and the force lag kappa: the error maps,
where each model holds, the kappa identification. The data and the verdict are
:func:`hpea_analysis.analysis.accuracy.accuracy_analysis`."""

from __future__ import annotations

import numpy as np

from hpea_analysis.analysis.accuracy import (F_FLOOR_N, VALID_REL, X_FLOOR_M, _unit_scale, accuracy_analysis,
                                             describe_region)
from hpea_analysis.control.settings import LinearPDSettings, MPC2Settings, MPC3Settings
from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text

__all__ = ["accuracy_section"]


def accuracy_section(ctx):
    """Report section: V13 error maps and the kappa identification."""
    p = ctx.params
    acc = ctx.get("accuracy_analysis", lambda: accuracy_analysis(p, quick=ctx.quick))
    maps1, maps2, fits, psi = acc.maps_mpc1, acc.maps_force, acc.kappa_fits, acc.psi
    maps = maps1 + maps2
    rows = []
    for m in maps:
        j = m.to_json()
        rows.append([m.model, m.name, "1-step" if m.n_samples == 1 else f"{m.n_samples}-step",
                     j["median_err_F_rel"], j["max_err_F_rel"], j["frac_F_below_10pct"],
                     j["frac_x_below_10pct"], j["region"], m.failed])
    blocks = [
        Text("Prediction error of each linear model against the nonlinear plant (V13): the plant starts at "
             "a point of the envelope, an input is held for one controller sample (10 ms) or for the "
             f"horizon N_p = {MPC2Settings().N_p}, and the model predicts from the same start. Error = max over the "
             "samples of |model - plant| / max(plant excursion, floor), for the pneumatic force F_p "
             f"(floor {F_FLOOR_N:g} N) and the position x_p (floor {X_FLOOR_M * 1e3:g} mm). MPC1 models are "
             "driven by the valve commands (`mpc1`: Table 1 lambda_8; `mpc1_secant`: lambda_8 = secant of "
             "(7), our variant); MPC2/MPC3 by F_p,d through the real inner PI loop. The 10 % threshold "
             "is our choice (*)."),
        Table(["model", "map", "horizon", "median F_p err", "max F_p err", "frac F_p err < 10 %",
               "frac x_p err < 10 %", "region where F_p err < 10 %", "failed runs"], rows,
              caption="Linearization validity over the operating envelope"),
    ]
    def best(model, n):
        ms = [m for m in maps if m.model == model and m.n_samples == n]
        return max(ms, key=lambda m: float(np.mean(m.err_F < VALID_REL)))

    summary = []
    for model in ("mpc1", "mpc1_secant", "mpc2", "mpc3"):
        for n in (1, MPC2Settings().N_p):
            m = best(model, n)
            summary.append(f"`{model}`, {n}-step: best map '{m.name}': F_p error < 10 % at "
                           f"{describe_region(m)}; median error {np.nanmedian(m.err_F):.3g}")
    blocks.append(Text("**Where each model holds** (F_p error < 10 %, the map where it holds most):"))
    blocks.append(Bullets(summary))
    blocks += _map_figures(maps1, maps2)
    # kappa
    krows = [[f.load, f.amplitude_N, f.kappa_fit_1_s, f.kappa_t63_1_s, f.delay_s * 1e3, f.final_fraction,
              f.fit_rms_rel] for f in fits]
    kap_blocked, kap_free = acc.kappa_blocked_1_s, acc.kappa_free_1_s
    blocks += [
        Text("**kappa of (24) identified on the real plant + PI loop.** Steps of F_p,d from rest at (16); "
             "fit of F_p(t) = F_p0 + g A (1 - exp(-kappa (t - t_d))) over "
             f"{fits[0].window_s * 1e3:.0f} ms (gain g, rate kappa and dead time t_d free). `blocked`: load held "
             "(pressure dynamics alone), `free`: Table 1 friction, the load moves."),
        Table(["load", "step F_p,d [N]", "kappa fit [1/s]", "1/t63 [1/s]", "dead time [ms]",
               "final fraction", "fit rms (rel.)"], krows, caption="First-order fits of the force step response"),
        Bullets([
            f"kappa (Table 1) = {MPC3Settings().kappa:g} 1/s; identified: blocked load {min(kap_blocked):.1f}-"
            f"{max(kap_blocked):.1f} 1/s, free load {min(kap_free):.1f}-{max(kap_free):.1f} 1/s "
            "(depends on the amplitude: small steps sit in the valve dead band of (7) and rely on the "
            "integral term, large ones saturate the valves).",
            "Psi K_p,p of (23) at (16) with the plant's orifice fully open: " + ", ".join(
                f"{k}: Psi = {v['Psi_Pa_s']:.3g} Pa/s, kappa = {v['kappa_1_s']:.1f} 1/s" for k, v in psi.items()),
        ]),
        _kappa_figure(fits, p),
    ]
    frac = acc.frac_F_below_10pct
    data = {
        "floors": {"F_floor_N": F_FLOOR_N, "x_floor_m": X_FLOOR_M, "valid_rel": VALID_REL},
        "maps": [m.to_json() for m in maps],
        "kappa_identification": {"kappa_table1_1_s": MPC3Settings().kappa, "fits": [f.to_json() for f in fits],
                                 "psi_at_op": psi},
    }
    return Section("accuracy", "Linearization accuracy (V13) and the force lag kappa", blocks,
                   json_files={"linearization.json": data},
                   results={"frac_F_below_10pct": frac,
                            "kappa_identified_blocked_1_s": [min(kap_blocked), max(kap_blocked)],
                            "kappa_identified_free_1_s": [min(kap_free), max(kap_free)]},
                   timings={"maps_wall_s": round(acc.maps_wall_s, 3), "kappa_wall_s": round(acc.kappa_wall_s, 3)},
                   checks=list(acc.checks))


def _map_figures(maps1, maps2):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = []
    for tag, maps, title in (("mpc1", maps1, "MPC1 models"), ("mpc23", maps2, "MPC2 / MPC3 models")):
        names = list(dict.fromkeys(m.name for m in maps))
        cols = list(dict.fromkeys((m.model, m.n_samples) for m in maps))
        fig, axes = plt.subplots(len(names), len(cols), figsize=(3.0 * len(cols), 2.6 * len(names)),
                                 squeeze=False)
        for m in maps:
            ax = axes[names.index(m.name), cols.index((m.model, m.n_samples))]
            fx, fy = _unit_scale(m.x_unit), _unit_scale(m.y_unit)
            E = np.log10(np.clip(m.err_F, 1e-4, 1e3))
            im = ax.pcolormesh(m.x / fx, m.y / fy, E, vmin=-3, vmax=2, cmap="viridis", shading="nearest")
            if np.nanmin(m.err_F) < VALID_REL < np.nanmax(m.err_F):
                ax.contour(m.x / fx, m.y / fy, m.err_F, levels=[VALID_REL], colors="w", linewidths=1.2)
            ax.set_title(f"{m.model}, {m.n_samples}-step\n{m.name}", fontsize=8)
            ax.set_xlabel(f"{m.x_name} [{m.x_unit}]", fontsize=7)
            ax.set_ylabel(f"{m.y_name} [{m.y_unit}]", fontsize=7)
            ax.tick_params(labelsize=6)
        fig.colorbar(im, ax=axes, shrink=0.6, label="log10 relative F_p error")
        figs.append(Figure(f"linearization_map_{tag}", fig,
                           f"{title}: log10 of the relative F_p prediction error over the operating "
                           "range; look at the white line (10 % error): inside it the linear model "
                           "predicts the pneumatic force well, outside (bright) it does not."))
    return figs


def _kappa_figure(fits, p):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharey=True)
    for ax, load in zip(axes, ("blocked", "free")):
        for f in fits:
            if f.load != load or f.amplitude_N <= 0:
                continue
            ax.plot(f.t * 1e3, (f.F - f.F[0]) / f.amplitude_N, label=f"{f.amplitude_N:g} N")
        tt = np.linspace(0, fits[0].window_s, 200)
        ax.plot(tt * 1e3, 1 - np.exp(-MPC3Settings().kappa * tt), "k--", label=f"(24), kappa = {MPC3Settings().kappa:g}")
        ax.set_title(f"{load} load")
        ax.set_xlabel("t [ms]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("(F_p - F_p0) / step")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return Figure("kappa_identification", fig,
                  "Normalized force step responses of the plant + PI loop against the first-order model "
                  "(24) (dashed): look at how the curves of the step sizes spread around the dashed one: "
                  "the model's single kappa fits only mid-size steps.")
