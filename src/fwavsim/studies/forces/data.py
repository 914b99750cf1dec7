"""The force-learning study's data (the seed paper's section IV-C; docs/studies.md): the
episodes of each split, their inputs and targets at two sampling rates, the physical
envelope of the targets, the fitted quasi-steady formula and what 50 Hz sampling loses.

**Episodes.** Each split is a set of study cells (:class:`fwavsim.studies.runner.Cell`) of
the ``forces`` preset: every episode draws its nominal wingbeat frequency and its mean wind
speed from the cell's ranges (from any direction, with fractal turbulence); the hover
trim sets the stroke amplitude for that frequency (and raises the frequency where the
amplitude saturates). :data:`CELLS` holds frequencies of 17-23 Hz out of training
(``test_frequency``) and mean winds of 4-5 m/s (``test_wind``); the last
``val_episodes`` of each training cell are the validation split.

**Samples.** One per logged state row (1000 Hz in the preset: ``dense``), and every
``rate / 50``-th of them (``50hz``, the paper's rate), after ``skip_s`` of start-up.

* Inputs (:data:`INPUTS`, SI): per wing the stroke, elevation and pitch angles (the logged
  angles wrapped to [-pi, pi]; they stay within the joint limits, far from the wrap) and
  their rates (the joints' velocities), the local wind at the wing relative to the body
  (``wind_<w> - v``, in the body frame: the air the wing meets apart from its own motion),
  and the wingbeat frequency (the rate of the logged phase).
* Targets (:data:`TARGETS`): per wing the signed lift (the translational lift projected on
  body z, ``signed_lift_<w>``) and the drag (the magnitude of the translational drag,
  ``drag_<w>_*``), both over the vehicle's weight.

**Envelope** (:func:`envelope`). A strip's translational force is at most
``1/2 rho c dr C_max U^2`` with ``C_max = max |(C_L, C_D)|`` over the angle of attack.
Its air speed is at most ``r (|phi_dot| + |theta_dot|) + d |psi_dot| + |w|`` (``d`` the
centre of pressure's distance from the pitch axis, ``w`` the local wind relative to the
body), and ``int c (a r + b)^2 dr <= S (a r2 R + b)^2`` since ``r1 <= r2``. So each wing's
``|(L, D)| <= 1/2 rho S C_max (r2 R (|phi_dot| + |theta_dot|) + d_max |psi_dot| + |w|)^2``,
times ``ENVELOPE_MARGIN`` for what the inputs leave out (the body's rotation). The study
reports the share of true samples outside it.

**Quasi-steady formula** (:class:`QuasiSteady`). Per wing, a flat plate at radius
``r2 R``: the air velocity relative to it in the plane of the stroke tangent and body z
(stroke rate and wind; the stroke plane is taken as level and elevation ignored), its
angle of attack ``a`` to the chord (from the pitch angle), ``q = 1/2 rho S |v|^2``; then
``L_z = k1 q sin(2a) e_L.z`` (``e_L`` the lift direction: perpendicular to the flow, on
the side the plate's normal force points) and ``D = q (k2 + k3 sin^2 a)``, the ``k`` fitted
by least squares on the training split.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fwavsim.aero.coefficients import force_coefficients
from fwavsim.aero.planform import wing_planform
from fwavsim.config import episode_from_dict
from fwavsim.config.schema import VehicleConfig
from fwavsim.io.reader import Episode
from fwavsim.studies.runner import Cell

ANGLES = ("phi", "theta", "psi")
INPUTS = [
    *(f"{a}_{w}" for w in "lr" for a in ANGLES),
    *(f"{a}_dot_{w}" for w in "lr" for a in ANGLES),
    *(f"air_{w}_{i}" for w in "lr" for i in "xyz"),
    "frequency_hz",
]
TARGETS = ["L_L", "D_L", "L_R", "D_R"]
PAPER_RATE_HZ = 50.0
ENVELOPE_MARGIN = 1.25


@dataclass(frozen=True)
class CellSpec:
    """A cell of the study: its name, split, and the ranges of nominal wingbeat frequency
    [Hz] and mean wind speed [m/s] its episodes draw from."""

    name: str
    split: str
    frequency_hz: tuple[float, float]
    wind_m_s: tuple[float, float]


CELLS = (
    CellSpec("train-low", "train", (10.0, 17.0), (0.0, 4.0)),
    CellSpec("train-high", "train", (23.0, 30.0), (0.0, 4.0)),
    CellSpec("test-frequency", "test_frequency", (17.0, 23.0), (0.0, 4.0)),
    CellSpec("test-wind-low", "test_wind", (10.0, 17.0), (4.0, 5.0)),
    CellSpec("test-wind-high", "test_wind", (23.0, 30.0), (4.0, 5.0)),
)
TEST_SETS = ("test_frequency", "test_wind")


def force_cells(base: dict, specs=CELLS) -> list[tuple[CellSpec, Cell]]:
    """Each spec's cell: ``base`` (an episode dict, the ``forces`` preset's fields) with
    the spec's ranges of frequency and mean wind speed, and a seed of its own drawn from
    ``base``'s and the cell's place, so that no two cells' episodes share their draws
    (turbulence, wind direction, the place within the frequency range)."""
    cells = []
    for k, spec in enumerate(specs):
        seed = int(np.random.SeedSequence([base["seed"], k]).generate_state(1, np.uint64)[0] >> 1)
        data = {
            **base,
            "seed": seed,
            "randomize": {
                **base.get("randomize", {}),
                "wingbeat_frequency_hz": list(spec.frequency_hz),
            },
            "wind": {**base["wind"], "speed_range_m_s": list(spec.wind_m_s)},
        }
        cells.append((spec, Cell({"cell": spec.name}, episode_from_dict(data))))
    return cells


def _body_rotations(state: dict) -> np.ndarray:
    """World-from-body rotation matrices (n, 3, 3) of the logged unit quaternions."""
    w, x, y, z = (state[c] for c in ("qw", "qx", "qy", "qz"))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )


def episode_samples(ep: Episode, skip_s: float) -> dict[str, np.ndarray]:
    """An episode's dense samples from ``skip_s`` [s] on: ``x`` (n, len(INPUTS)), ``y``
    (n, 4) over the weight, ``t_us`` (n,), ``phase`` (n,) [rad], and ``weight_n``."""
    state = ep.require("state", ["phi_dot_l", "signed_lift_l", "wind_l_x", "wingbeat_phase"])
    vehicle = VehicleConfig.model_validate(ep.meta["config"]["vehicle"])
    weight = vehicle.total_mass_kg * ep.meta["config"]["sim"]["gravity_m_s2"]
    t = state["t_us"] * 1e-6
    frequency = np.gradient(np.unwrap(state["wingbeat_phase"]), t) / (2 * math.pi)
    rot_t = np.transpose(_body_rotations(state), (0, 2, 1))  # body from world
    velocity = np.column_stack([state["vx"], state["vy"], state["vz"]])
    columns = [state[c] for c in INPUTS[:12]]
    for w in "lr":
        wind = np.column_stack([state[f"wind_{w}_{i}"] for i in "xyz"])
        air = np.einsum("nij,nj->ni", rot_t, wind - velocity)
        columns += [air[:, 0], air[:, 1], air[:, 2]]
    columns.append(frequency)
    drag = [
        np.linalg.norm(np.column_stack([state[f"drag_{w}_{i}"] for i in "xyz"]), axis=1)
        for w in "lr"
    ]
    y = np.column_stack([state["signed_lift_l"], drag[0], state["signed_lift_r"], drag[1]])
    keep = t >= skip_s
    return {
        "x": np.column_stack(columns)[keep],
        "y": y[keep] / weight,
        "t_us": state["t_us"][keep],
        "phase": state["wingbeat_phase"][keep],
        "weight_n": weight,
    }


@dataclass
class ForceSet:
    """Samples of a split at one rate: inputs ``x`` (n, 19), targets ``y`` (n, 4) over the
    weight, the episode of each (``episode``, an index into ``episodes``), ``t_us``,
    ``phase`` [rad], and ``next`` (n,): the index of each sample's successor in its
    episode, or -1 for an episode's last."""

    x: np.ndarray
    y: np.ndarray
    episode: np.ndarray
    t_us: np.ndarray
    phase: np.ndarray
    episodes: list[str]

    @property
    def next(self) -> np.ndarray:
        """Each sample's successor in its episode (the next index), or -1 for an episode's last."""
        nxt = np.arange(1, len(self.episode) + 1)
        last = np.r_[self.episode[1:] != self.episode[:-1], True]
        nxt[last] = -1
        return nxt

    def __len__(self) -> int:
        return len(self.y)


def build_set(samples: list[tuple[str, dict]], every: int = 1) -> ForceSet:
    """The samples of ``(name, episode_samples(...))`` pairs, every ``every``-th row of
    each episode."""
    parts = [
        (name, {k: v[::every] for k, v in s.items() if k != "weight_n"}) for name, s in samples
    ]
    if not parts:
        return ForceSet(
            np.zeros((0, len(INPUTS))),
            np.zeros((0, 4)),
            np.zeros(0, int),
            np.zeros(0, np.int64),
            np.zeros(0),
            [],
        )
    return ForceSet(
        np.concatenate([p["x"] for _, p in parts]),
        np.concatenate([p["y"] for _, p in parts]),
        np.concatenate([np.full(len(p["y"]), k) for k, (_, p) in enumerate(parts)]),
        np.concatenate([p["t_us"] for _, p in parts]),
        np.concatenate([p["phase"] for _, p in parts]),
        [name for name, _ in parts],
    )


@dataclass(frozen=True)
class WingGeometry:
    """What the envelope and the formula know of the wing: length R [m], area S [m^2],
    r2_hat, the largest distance of a strip's centre of pressure from the pitch axis [m],
    air density [kg/m^3], C_max and the weight [N]."""

    length_m: float
    area_m2: float
    r2_hat: float
    cp_offset_m: float
    rho: float
    c_max: float
    weight_n: float

    @classmethod
    def of(cls, vehicle: VehicleConfig, rho: float, gravity: float) -> WingGeometry:
        """``vehicle``'s wing geometry at air density ``rho`` [kg/m^3] and ``gravity`` [m/s^2]."""
        wing, aero = vehicle.wing, vehicle.aero
        planform = wing_planform(wing)
        alpha = np.linspace(0.0, math.pi / 2, 901)
        cl, cd = force_coefficients(aero.model, alpha, aero.cl_max, aero.cd_min, aero.cd_max)
        chord_max = float(planform.chord(planform.strips(aero.n_strips).r).max())
        offset = abs(vehicle.cp_chord_fraction - wing.pitch_axis_chord_fraction) * chord_max
        return cls(
            wing.length_m,
            planform.area_m2,
            planform.r_hat_moment(2),
            offset,
            rho,
            float(np.hypot(cl, cd).max()),
            vehicle.total_mass_kg * gravity,
        )


def envelope(x: np.ndarray, g: WingGeometry) -> np.ndarray:
    """Each wing's bound on ``|(L, D)|`` over the weight (n, 2), from raw inputs ``x``."""
    out = []
    for k, w in enumerate("lr"):
        phi_dot, theta_dot, psi_dot = (x[:, INPUTS.index(f"{a}_dot_{w}")] for a in ANGLES)
        air = np.linalg.norm(x[:, 12 + 3 * k : 15 + 3 * k], axis=1)
        speed = (
            g.r2_hat * g.length_m * (np.abs(phi_dot) + np.abs(theta_dot))
            + g.cp_offset_m * np.abs(psi_dot)
            + air
        )
        out.append(ENVELOPE_MARGIN * 0.5 * g.rho * g.area_m2 * g.c_max * speed**2 / g.weight_n)
    return np.column_stack(out)


def outside_envelope(y: np.ndarray, env: np.ndarray) -> float:
    """The share of samples (and wings) whose ``|(L, D)|`` exceeds the envelope."""
    force = np.column_stack([np.hypot(y[:, 0], y[:, 1]), np.hypot(y[:, 2], y[:, 3])])
    return float(np.mean(force > env)) if len(y) else float("nan")


def _plate_terms(x: np.ndarray, g: WingGeometry, w: str) -> tuple[np.ndarray, ...]:
    """Per sample of wing ``w``: ``q`` over the weight, sin(2a), sin(a)^2 and e_L.z."""
    k = "lr".index(w)
    phi, psi = x[:, INPUTS.index(f"phi_{w}")], x[:, INPUTS.index(f"psi_{w}")]
    phi_dot = x[:, INPUTS.index(f"phi_dot_{w}")]
    air = x[:, 12 + 3 * k : 15 + 3 * k]
    # The stroke tangent (the wing's direction of travel at phi_dot > 0), level stroke plane:
    # the left wing's span is +y at phi = 0 and swings towards +x; the right mirrors it.
    sign = -1.0 if w == "l" else 1.0
    tangent = np.column_stack([np.cos(phi), sign * np.sin(phi), np.zeros_like(phi)])
    vt = np.einsum("ni,ni->n", air, tangent) - g.r2_hat * g.length_m * phi_dot
    vz = air[:, 2]
    speed = np.hypot(vt, vz)
    ut, uz = vt / np.maximum(speed, 1e-9), vz / np.maximum(speed, 1e-9)
    ct, cz = -np.sin(psi), -np.cos(psi)  # chord, leading to trailing edge
    sin_a = np.abs(ct * uz - cz * ut)
    cos_a = np.abs(ct * ut + cz * uz)
    nt, nz = -cz, ct  # chord normal
    s = np.sign(nt * ut + nz * uz)  # the normal force follows the air's normal component
    dt, dz = s * nt, s * nz
    along = dt * ut + dz * uz
    lt, lz = dt - along * ut, dz - along * uz
    lz = lz / np.maximum(np.hypot(lt, lz), 1e-9)
    q = 0.5 * g.rho * g.area_m2 * speed**2 / g.weight_n
    return q, 2 * sin_a * cos_a, sin_a**2, lz


class QuasiSteady:
    """The fitted quasi-steady formula (module docstring): :meth:`fit`, then
    :meth:`predict` (n, 4) over the weight."""

    def __init__(self, geometry: WingGeometry):
        self.geometry = geometry
        self.coefficients: dict[str, list[float]] = {}

    def _basis(self, x: np.ndarray) -> list[np.ndarray]:
        basis = []
        for w in "lr":
            q, sin2a, sin_a2, lz = _plate_terms(x, self.geometry, w)
            basis += [np.column_stack([q * sin2a * lz]), np.column_stack([q, q * sin_a2])]
        return basis

    def fit(self, x: np.ndarray, y: np.ndarray) -> QuasiSteady:
        """Fit each target's coefficients to inputs ``x`` (n, 19), targets ``y`` (n, 4); itself."""
        for k, (name, b) in enumerate(zip(TARGETS, self._basis(x), strict=True)):
            coef, *_ = np.linalg.lstsq(b, y[:, k], rcond=None)
            self.coefficients[name] = coef.tolist()
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        """The formula's lift and drag (n, 4) over the weight at inputs ``x`` (n, 19)."""
        return np.column_stack(
            [
                b @ np.asarray(self.coefficients[name])
                for name, b in zip(TARGETS, self._basis(x), strict=True)
            ]
        )


def r2_rmse(y: np.ndarray, prediction: np.ndarray) -> dict:
    """Per target: R^2 (1 - SS_res / SS_tot) and RMSE (in the targets' units, here the
    weight), and their means over the targets."""
    out: dict = {}
    for k, name in enumerate(TARGETS):
        res = y[:, k] - prediction[:, k]
        tot = y[:, k] - y[:, k].mean()
        out[name] = {
            "r2": float(1.0 - (res @ res) / (tot @ tot)),
            "rmse": float(np.sqrt(np.mean(res**2))),
        }
    out["mean"] = {m: float(np.mean([out[t][m] for t in TARGETS])) for m in ("r2", "rmse")}
    return out


def aliasing(samples: list[dict], every: int, rate_hz: float) -> dict:
    """What sampling at ``rate_hz / every`` loses, over episodes' dense ``samples``
    (:func:`episode_samples`; signed lift of the left wing, over the weight):
    ``power_above_nyquist`` (the share of the signal's variance above the coarse rate's
    Nyquist frequency, from the dense spectrum), ``reconstruction_rmse`` (RMS error of the
    coarse samples' linear interpolation at the dense times) against ``signal_rms``, and
    the signal's dominant frequency in the dense spectrum and where it appears in the
    coarse samples' (``dominant_hz``, ``apparent_hz``: means over the episodes, and
    ``apparent_error_hz``, the mean |difference|)."""
    nyquist = rate_hz / every / 2
    shares, errors, rms, true_f, seen_f = [], [], [], [], []
    for s in samples:
        lift, t = s["y"][:, 0], s["t_us"] * 1e-6
        if len(lift) < 4 * every:
            continue
        centred = lift - lift.mean()
        power = np.abs(np.fft.rfft(centred)) ** 2
        freq = np.fft.rfftfreq(len(centred), 1.0 / rate_hz)
        shares.append(float(power[freq > nyquist].sum() / power[1:].sum()))
        true_f.append(float(freq[1:][np.argmax(power[1:])]))
        coarse_t, coarse = t[::every], lift[::every]
        inside = t <= coarse_t[-1]
        errors.append(np.interp(t[inside], coarse_t, coarse) - lift[inside])
        rms.append(centred)
        spectrum = np.abs(np.fft.rfft(coarse - coarse.mean()))
        seen_f.append(
            float(np.fft.rfftfreq(len(coarse), every / rate_hz)[1:][np.argmax(spectrum[1:])])
        )
    if not shares:
        return {}
    return {
        "coarse_rate_hz": rate_hz / every,
        "nyquist_hz": nyquist,
        "power_above_nyquist": float(np.mean(shares)),
        "reconstruction_rmse": float(np.sqrt(np.mean(np.concatenate(errors) ** 2))),
        "signal_rms": float(np.sqrt(np.mean(np.concatenate(rms) ** 2))),
        "dominant_hz": float(np.mean(true_f)),
        "apparent_hz": float(np.mean(seen_f)),
        "apparent_error_hz": float(np.mean(np.abs(np.subtract(true_f, seen_f)))),
        "episodes": len(shares),
    }
