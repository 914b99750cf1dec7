"""The force study's figures (docs/studies.md), PNGs written atomically into the study
directory: ``fig8_forces.png`` (the seed paper's Fig. 8: signed lift over the down- and
upstroke, and the kinematic action space), ``aliasing.png`` (a test episode's lift at the
dense rate and at 50 Hz, and their spectra), ``predictions.png`` (every model against the
truth over a few wingbeats of a test episode) and ``learning_curves.png``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fwavsim.studies.runner import write_file

MAX_POINTS = 5000  # scatter plots draw at most this many samples (evenly spaced)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    from fwavsim.io.png import PNG_METADATA

    write_file(path, lambda p: fig.savefig(p, dpi=110, metadata=PNG_METADATA, format="png"))
    _plt().close(fig)


def _thin(n: int) -> np.ndarray:
    return np.linspace(0, n - 1, min(n, MAX_POINTS)).round().astype(int)


def fig8(path: Path, train) -> None:
    """Left: the left wing's signed lift against the wingbeat phase, downstroke (stroke
    rate > 0) and upstroke apart. Right: its (stroke, elevation, pitch) angles, coloured by
    the signed lift."""
    from fwavsim.studies.forces.data import INPUTS

    plt = _plt()
    keep = _thin(len(train))
    lift, x, phase = train.y[keep, 0], train.x[keep], train.phase[keep]
    down = x[:, INPUTS.index("phi_dot_l")] > 0
    fig = plt.figure(figsize=(11, 4.2))
    a = fig.add_subplot(1, 2, 1)
    a.scatter(phase[down], lift[down], s=1, alpha=0.3, label="downstroke")
    a.scatter(phase[~down], lift[~down], s=1, alpha=0.3, label="upstroke")
    a.axhline(0.0, color="k", lw=0.6)
    a.set(
        xlabel="wingbeat phase [rad]",
        ylabel="signed lift L_L / weight",
        title="signed lift over the wingbeat (training split)",
    )
    a.legend(markerscale=8, fontsize=8)
    b = fig.add_subplot(1, 2, 2, projection="3d")
    angles = np.degrees([x[:, INPUTS.index(f"{n}_l")] for n in ("phi", "theta", "psi")])
    sc = b.scatter(*angles, c=lift, s=1, cmap="coolwarm")
    b.set(
        xlabel="stroke phi [deg]",
        ylabel="elevation theta [deg]",
        zlabel="pitch psi [deg]",
        title="kinematic action space (left wing)",
    )
    fig.colorbar(sc, ax=b, shrink=0.7, pad=0.12, label="L_L / weight")
    fig.tight_layout()
    _save(fig, path)


def aliasing_figure(path: Path, sample: dict, every: int, rate_hz: float) -> None:
    """A test episode's signed lift: 0.3 s at the dense rate with the 50 Hz samples and
    their linear interpolation, and both spectra with the 50 Hz Nyquist frequency."""
    plt = _plt()
    t, lift = sample["t_us"] * 1e-6, sample["y"][:, 0]
    frequency = float(np.median(sample["x"][:, -1]))
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    window = t <= t[0] + 0.3
    coarse_t, coarse = t[::every], lift[::every]
    cw = coarse_t <= t[0] + 0.3
    a.plot(t[window], lift[window], lw=1.0, label=f"{rate_hz:g} Hz")
    a.plot(coarse_t[cw], coarse[cw], "o--", ms=4, lw=0.8, label=f"{rate_hz / every:g} Hz")
    a.set(
        xlabel="time [s]", ylabel="L_L / weight", title=f"signed lift, wingbeat {frequency:.1f} Hz"
    )
    a.legend(fontsize=8)
    for values, step, label in (
        (lift, 1, f"{rate_hz:g} Hz"),
        (coarse, every, f"{rate_hz / every:g} Hz"),
    ):
        spectrum = np.abs(np.fft.rfft(values - values.mean())) / len(values)
        b.plot(np.fft.rfftfreq(len(values), step / rate_hz), spectrum, lw=1.0, label=label)
    b.axvline(rate_hz / every / 2, color="k", ls=":", lw=0.8, label="50 Hz Nyquist")
    b.axvline(frequency, color="C3", ls="--", lw=0.8, label="wingbeat frequency")
    b.set(
        xlim=(0, min(rate_hz / 2, 5 * frequency)),
        xlabel="frequency [Hz]",
        ylabel="amplitude [weight]",
        title="spectra",
    )
    b.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def predictions_figure(path: Path, test, trained: dict, wingbeats: float = 4.0) -> None:
    """Every model's left-wing lift and drag against the truth over ``wingbeats`` of the
    first test episode."""
    plt = _plt()
    first = test.episode == 0
    x, y, t = test.x[first], test.y[first], test.t_us[first] * 1e-6
    span = wingbeats / float(np.median(x[:, -1]))
    window = t <= t[0] + span
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    for k, ax in zip((0, 1), axes, strict=True):
        ax.plot(t[window], y[window, k], "k", lw=2.0, label="truth (blade element)")
        for key, model in trained.items():
            ax.plot(t[window], model.predict(x[window])[:, k], lw=1.0, label=key)
        ax.set_ylabel(("L_L", "D_L")[k] + " / weight")
    axes[0].legend(fontsize=7, ncol=2)
    axes[1].set_xlabel("time [s]")
    fig.tight_layout()
    _save(fig, path)


def curves_figure(path: Path, results: dict) -> None:
    """Each trained network's loss and validation RMSE over the updates."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
    for key, r in results["models"].items():
        if r["curve"]:
            steps = [c["step"] for c in r["curve"]]
            a.plot(steps, [c["train_loss"] for c in r["curve"]], label=key)
            b.plot(steps, [100 * c["val_rmse"] for c in r["curve"]], label=key)
    a.set(xlabel="update", ylabel="training loss", yscale="log")
    b.set(xlabel="update", ylabel="validation RMSE [% weight]", yscale="log")
    a.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)


def force_figures(out: Path, results: dict, sets: dict, trained: dict, samples: dict) -> list:
    """All four figures; their paths."""
    every = round(results["data"]["dense_rate_hz"] / results["data"]["paper_rate_hz"])
    paths = [
        out / n
        for n in ("fig8_forces.png", "aliasing.png", "predictions.png", "learning_curves.png")
    ]
    fig8(paths[0], sets["dense"]["train"])
    aliasing_figure(
        paths[1], samples["test_frequency"][0][1], every, results["data"]["dense_rate_hz"]
    )
    predictions_figure(paths[2], sets["dense"]["test_frequency"], trained)
    curves_figure(paths[3], results)
    return paths
