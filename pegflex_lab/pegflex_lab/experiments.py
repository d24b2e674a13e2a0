# SPDX-License-Identifier: Apache-2.0
"""
The transfer experiments of the paper's sections 3.3.3, 4.2 and 5 on the stand-in (ROS-free).

- :func:`two_step`: sample control points from the simulation density, try them on the stand-in
  (one fresh perturbation each), learn a new density from those outcomes (``source=real``) and
  compare the argmax of both densities on the same fresh trials.
- :func:`transfer`: the simulation density's cp for objects it never saw, against the straight
  line (cp = 0.5, 0.5, 0.5) and the best cp of the nearest training object, on paired trials.
- :func:`closed_loop`: a camera observes the grasped object's true sag (ground truth plus
  noise); the cell fits the effective Young's modulus and the grasp offset to it, remodels the
  object (features, P0) and inserts; against the uncorrected model on the same trials.
- :func:`dynamic_transfer`: the transfer's learned and camera-corrected cps of the objects
  inside the training range judged by the dynamic pybullet chain (its clamp driven along the
  plan) on the first draws of the same EVALUATION stream, beside the quasi-static outcome of
  those draws.

Every table is judged by the quasi-static stand-in (:meth:`StandIn.evaluate`) except
:func:`dynamic_transfer`'s, which is judged by :func:`pegflex_lab.standin.evaluate_dynamic`.

Every result carries its trial count and 95 % confidence intervals (Wilson for rates, normal
for mean clearances). Randomness comes from ``numpy.random.default_rng((seed, crc32(name)))``
per object, so a run is repeatable and an object's trials do not depend on the others.
"""

from dataclasses import dataclass, field
import functools
import math
import os
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from pegflex_lab.standin import EXACT, object_rng, Perturbation, StandIn, trials

#: Random streams per object (:func:`pegflex_lab.standin.object_rng`): 0 is the systematic E
#: error; every comparison draws its trials from EVALUATION, so one cp meets the same draws in
#: every table (two-step, transfer, closed loop, sensitivity) and the tables are paired.
LEARNING, EVALUATION, CAMERA_NOISE = 1, 2, 7

#: z of a two-sided 95 % interval.
Z95 = 1.959963984540054
#: The straight-line control point (the curve through the middle of P0 and P1).
STRAIGHT = (0.5, 0.5, 0.5)


def wilson(successes: int, n: int, z: float = Z95) -> Tuple[float, float]:
    """Return the Wilson score interval (low, high) of a success rate."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # exact at the ends (rounding would put 1.0 a hair outside its own interval)
    low = 0.0 if successes <= 0 else min(p, max(0.0, centre - half))
    high = 1.0 if successes >= n else max(p, min(1.0, centre + half))
    return low, high


@dataclass(frozen=True)
class Rate:
    """A success rate with its Wilson interval and the mean minimal clearance [m] with its CI."""

    successes: int
    n: int
    low: float
    high: float
    clearance: float           # [m] mean minimal clearance over all trials (0 on contact)
    clearance_half: float      # [m] half width of its 95 % interval
    success_clearance: float = float('nan')  # [m] mean minimal clearance of the successes

    @property
    def rate(self) -> float:
        """Return successes / n."""
        return self.successes / self.n if self.n else float('nan')

    @staticmethod
    def of(success: np.ndarray, clearance: np.ndarray) -> 'Rate':
        """Summarise trials: success (n,) bool, clearance (n,) [m]."""
        success = np.asarray(success, dtype=bool).reshape(-1)
        clearance = np.asarray(clearance, dtype=np.float64).reshape(-1)
        n, k = int(success.size), int(success.sum())
        low, high = wilson(k, n)
        half = Z95 * float(clearance.std(ddof=1)) / math.sqrt(n) if n > 1 else float('nan')
        ok = float(clearance[success].mean()) if k else float('nan')
        return Rate(k, n, low, high, float(clearance.mean()) if n else float('nan'), half, ok)

    def text(self) -> str:
        """Return e.g. '97.5 % [94.3, 98.9] (195/200), 3.12 +- 0.10 mm'."""
        return (f'{100 * self.rate:.1f} % [{100 * self.low:.1f}, {100 * self.high:.1f}] '
                f'({self.successes}/{self.n}), {1e3 * self.clearance:.2f} +- '
                f'{1e3 * self.clearance_half:.2f} mm')

    def as_dict(self) -> Dict[str, float]:
        """Return the figures as a JSON-able dict."""
        return {'successes': self.successes, 'n': self.n, 'rate': self.rate, 'low': self.low,
                'high': self.high, 'clearance_m': self.clearance,
                'clearance_half_m': self.clearance_half,
                'success_clearance_m': self.success_clearance}


@dataclass
class Density:
    """The simulation density and what it was learned on."""

    kde: Any                                     # pegflex_learning.density.CompoundKDE
    config: Any                                  # its DensityConfig
    training: Dict[str, np.ndarray] = field(default_factory=dict)   # object id -> features
    source: str = ''

    @staticmethod
    def load(path: str, objects: Optional[Sequence[str]] = None, config: Any = None
             ) -> 'Density':
        """
        Build the density of a dataset (npz/CSV export) or an experience store (.sqlite).

        :param objects: learn on these object ids only (default: all in the file).
        """
        from pegflex_learning.density import CompoundKDE, DensityConfig
        from pegflex_learning.store import ExperienceStore, read_arrays
        if path.endswith(('.sqlite', '.db')):
            with ExperienceStore(path, read_only=True) as store:
                arr = store.arrays()
        else:
            arr = read_arrays(path)
        keep = arr.success.copy()
        if objects is not None:
            keep &= np.isin(arr.object_id, list(objects))
        config = config or DensityConfig()
        kde = CompoundKDE.from_particles(arr.object_id[keep], arr.features[keep], arr.cp[keep],
                                         arr.min_clearance[keep], config)
        training = {}
        for name in np.unique(arr.object_id[keep]):
            training[str(name)] = arr.features[np.flatnonzero(arr.object_id == name)[0]]
        return Density(kde, config, training, path)

    def best_cp(self, features: np.ndarray) -> np.ndarray:
        """Return the argmax cp (3,) for features (raises QueryError when unsupported)."""
        return np.asarray(self.kde.query(features).cp, dtype=np.float64)

    def nearest(self, features: np.ndarray) -> Tuple[str, float]:
        """Return the training object nearest in feature space and its distance."""
        names = sorted(self.training)
        d = [float(np.linalg.norm(self.training[n] - features)) for n in names]
        i = int(np.argmin(d))
        return names[i], d[i]

    def outside(self, features: np.ndarray) -> float:
        """Return how far features lie outside the training objects' per-feature range."""
        t = np.array([self.training[n] for n in sorted(self.training)])
        out = np.maximum(t.min(axis=0) - features, 0.0) + \
            np.maximum(features - t.max(axis=0), 0.0)
        return float(np.linalg.norm(out))

    def inside(self, features: np.ndarray) -> bool:
        """Return whether features lie within one sigma_o of the training range."""
        return self.outside(features) <= self.config.sigma_o


def sample_cps(kde: Any, features: np.ndarray, n: int, rng: np.random.Generator
               ) -> np.ndarray:
    """
    Draw n control points from the density conditioned on features (the paper's step 2 input).

    A kernel is picked with its mixture weight, then a point from its Gaussian (box units);
    draws outside the search box are drawn again (the density is truncated to the box).
    """
    cond = kde.conditional(features)
    u = np.asarray(cond.u, dtype=np.float64)
    s2 = np.broadcast_to(np.asarray(cond.s2, dtype=np.float64), (len(u),))
    weight = np.asarray(cond.a, dtype=np.float64) * (2.0 * np.pi * s2) ** 1.5
    weight = weight / weight.sum()
    out = np.empty((0, 3))
    while len(out) < n:
        pick = rng.choice(len(u), size=2 * n, p=weight)
        x = u[pick] + rng.standard_normal((2 * n, 3)) * np.sqrt(s2[pick])[:, None]
        out = np.vstack([out, x[np.all((x >= 0.0) & (x <= 1.0), axis=1)]])
    return kde.config.box.unstandardise(out[:n])


def standin(name: str, geometry: Any, perturbation: Perturbation, seed: int,
            bias: Optional[float] = None, truth: str = 'model', fem_settings: Any = None,
            task: Any = None) -> StandIn:
    """
    Return the stand-in of a catalogue name or mesh file, with its systematic E error.

    :param bias: the object's relative E error in this cell; None: drawn from the seed.
    :param truth: 'model' (model-consistent) or 'independent' (finite elements).
    :param task: a :class:`pegflex_lab.task.TaskSetting` or its key (None: tip-levelled).
    """
    from pegflex_sim.objects import resolve
    from pegflex_lab.task import task as task_setting
    obj = resolve(name)
    if bias is None:
        bias = perturbation.bias(seed, obj.object_id)
    if not hasattr(task, 'key'):
        task = task_setting(task)
    return StandIn(obj, geometry, bias=bias, truth=truth, fem_settings=fem_settings,
                   task=task)


@functools.lru_cache(maxsize=2)
def _loaded(path: str) -> 'Density':
    return Density.load(path)


def _learn_object(name: str, kde: Any, geometry: Any, learn: int, perturbation: Perturbation,
                  seed: int, bias: Optional[float], truth: str, fem_settings: Any,
                  task: Any) -> Tuple[List[Any], Dict[str, float]]:
    """Step 2 for one object: ``learn`` cps sampled from the density (or its file), each once."""
    from pegflex_learning.store import Experience
    if isinstance(kde, str):
        kde = _loaded(kde).kde
    si = standin(name, geometry, perturbation, seed, bias, truth, fem_settings, task)
    rng = object_rng(seed, si.obj.object_id, LEARNING)
    cps = sample_cps(kde, si.features, learn, rng)
    draws = perturbation.sample(rng, learn)
    success = np.zeros(learn, dtype=bool)
    clearance = np.zeros(learn)
    for i in range(learn):
        s, c = si.evaluate(cps[i:i + 1], draws[i])
        success[i], clearance[i] = s[0], c[0]
    real = [Experience(si.obj.object_id, si.features, cps[i], bool(success[i]),
                       float(clearance[i]), 'real') for i in range(learn)]
    return real, Rate.of(success, clearance).as_dict()


def two_step(density: Density, names: Sequence[str], geometry: Any, learn: int = 200,
             evaluate: int = 200, perturbation: Perturbation = Perturbation(), seed: int = 0,
             store_path: Optional[str] = None, bias: Optional[float] = None,
             truth: str = 'model', fem_settings: Any = None, task: Any = None,
             jobs: int = 1) -> Dict[str, Any]:
    """
    Two-step learning (paper 3.3.3) for the training objects ``names``.

    Per object: ``learn`` cps sampled from the simulation density, each tried once on the
    stand-in (its own perturbation) and stored as a ``real`` experience; the real density is
    built from all objects' real experiences (the same bandwidths and weighting). Then the
    argmax of the simulation density ("before") and of the real density ("after") are tried
    on the same ``evaluate`` fresh perturbations (``evaluate=0``: not).

    :param store_path: keep the real experiences in this SQLite store (default: in memory).
    :param bias: every object's systematic E error (default: drawn per object from the seed).
    :param truth: the stand-in's truth, 'model' or 'independent' (finite elements).
    :param task: the task setting (:mod:`pegflex_lab.task`; key or setting) the density was
        swept in.
    :param jobs: local processes for step 2 (the independent truth's tables cost most).
    :return: ``{'objects': {name: {...}}, 'learn': n, 'evaluate': n}``.
    """
    from concurrent.futures import ProcessPoolExecutor
    from pegflex_learning.density import CompoundKDE, QueryError
    from pegflex_learning.store import ExperienceStore
    from pegflex_sim.evaluate import evaluate_fast
    # the density's caches hold locks (not picklable): worker processes load it from its file
    parallel = jobs > 1 and len(names) > 1 and os.path.exists(density.source)
    kde = density.source if parallel else density.kde
    args = [(name, kde, geometry, learn, perturbation, seed, bias, truth, fem_settings, task)
            for name in names]
    if parallel:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            outcomes = list(pool.map(_learn_object, *zip(*args)))
    else:
        outcomes = [_learn_object(*a) for a in args]
    real: List[Any] = [e for exps, _ in outcomes for e in exps]
    learned = {name: rate for name, (_, rate) in zip(names, outcomes)}
    if store_path:
        with ExperienceStore(store_path) as store:
            store.add_many(real)
            store.set_metadata('truth', truth)
            if task is not None:
                store.set_metadata('task', getattr(task, 'key', task))
    ok = [e for e in real if e.success]
    kde_real = CompoundKDE.from_particles([e.object_id for e in ok],
                                          np.array([e.features for e in ok]),
                                          np.array([e.cp for e in ok]),
                                          np.array([e.min_clearance for e in ok]),
                                          density.config)
    results = {}
    for name in names if evaluate > 0 else ():
        si = standin(name, geometry, perturbation, seed, bias, truth, fem_settings, task)
        rng = object_rng(seed, si.obj.object_id, EVALUATION)
        before = density.best_cp(si.features)
        try:
            after = np.asarray(kde_real.query(si.features).cp, dtype=np.float64)
        except QueryError:  # no real success near this object: keep the simulation's cp
            after = before
        draws = perturbation.sample(rng, evaluate)
        success, clearance = trials(si, np.array([before, after]), draws)
        sim_s, sim_c = evaluate_fast(si.nominal, np.array([before, after]))  # simulation
        results[name] = {
            'bias': si.bias, 'cp_sim': before.tolist(), 'cp_real': after.tolist(),
            'sampled': learned[name],
            'before': Rate.of(success[:, 0], clearance[:, 0]).as_dict(),
            'after': Rate.of(success[:, 1], clearance[:, 1]).as_dict(),
            'sim_clearance_before_m': float(sim_c[0]) if sim_s[0] else 0.0,
            'sim_clearance_after_m': float(sim_c[1]) if sim_s[1] else 0.0,
        }
    return {'objects': results, 'learn': learn, 'evaluate': evaluate,
            'perturbation': perturbation.describe(), 'seed': seed, 'truth': truth,
            'sampled': learned, 'real_experiences': len(real), 'real_particles': len(ok)}


def transfer(density: Density, names: Sequence[str], geometry: Any, n: int = 200,
             perturbation: Perturbation = Perturbation(), seed: int = 0,
             camera: Optional['Camera'] = None) -> Dict[str, Any]:
    """
    Try the simulation density's cp on objects it did not learn on, against two baselines.

    Per object, on the same ``n`` perturbations (paired): ``learned`` (argmax of the density at
    the object's features), ``straight`` (cp = 0.5, 0.5, 0.5), ``nearest`` (the argmax at the
    features of the nearest training object: its best cp). Also each cp's outcome in
    simulation (``sim``: on the cell's model of the object, as the sweep judges it). With a
    ``camera``, also ``camera``: the learned cp after the camera's correction of the model
    (:func:`correct_and_insert`), on the same draws. An object is *inside* the training range
    when its features lie within one sigma_o of the training objects' per-feature range.
    """
    from pegflex_learning.density import QueryError
    from pegflex_sim.evaluate import evaluate_fast
    out = {}
    for name in names:
        si = standin(name, geometry, perturbation, seed)
        nearest, distance = density.nearest(si.features)
        cps = {'straight': np.array(STRAIGHT), 'nearest': density.best_cp(density.training[
            nearest])}
        try:
            cps['learned'] = density.best_cp(si.features)
        except QueryError as exc:  # no particle near these features: the cell would refuse
            cps['learned'] = None
            refused = str(exc)
        else:
            refused = ''
        methods = [m for m in ('learned', 'straight', 'nearest') if cps[m] is not None]
        rng = object_rng(seed, si.obj.object_id, EVALUATION)
        draws = perturbation.sample(rng, n)
        stacked = np.array([cps[m] for m in methods])
        corrected = camera is not None and cps['learned'] is not None
        width = len(methods) + int(corrected)
        success = np.zeros((n, width), dtype=bool)
        clearance = np.zeros((n, width))
        noise = object_rng(seed, si.obj.object_id, CAMERA_NOISE)
        camera_refused = 0
        for i, draw in enumerate(draws):
            truth = si.truth(draw)
            s, c = evaluate_fast(truth.prepared, stacked)
            success[i, :len(methods)], clearance[i, :len(methods)] = s, c
            if corrected:
                fix = correct_and_insert(si, density, truth, camera, noise)
                success[i, -1], clearance[i, -1] = fix.success, fix.clearance
                camera_refused += bool(fix.refused)
        sim_s, sim_c = evaluate_fast(si.nominal, stacked)  # in simulation: the cell's model
        rated = methods + (['camera'] if corrected else [])
        out[si.obj.object_id] = {
            'source': si.obj.source, 'bias': si.bias,
            'free_length_m': float(si.nominal.chain.free_length),
            'inside': density.inside(si.features), 'outside_distance': density.outside(
                si.features), 'nearest': nearest, 'nearest_distance': distance,
            'refused': refused, 'camera_refused': camera_refused,
            'cp': {m: (None if cps[m] is None else np.asarray(cps[m]).tolist()) for m in cps},
            'rates': {m: Rate.of(success[:, j], clearance[:, j]).as_dict()
                      for j, m in enumerate(rated)},
            'sim': {m: {'success': bool(sim_s[j]),
                        'clearance_m': float(sim_c[j]) if sim_s[j] else 0.0}
                    for j, m in enumerate(methods)},
        }
    return {'objects': out, 'n': n, 'perturbation': perturbation.describe(), 'seed': seed,
            'training': sorted(density.training), 'sigma_o': density.config.sigma_o}


def sensitivity(density: Density, name: str, geometry: Any, n: int = 200,
                perturbation: Perturbation = Perturbation(), seed: int = 0
                ) -> Dict[str, Any]:
    """
    Return the learned cp's rate under each error alone, and under all of them.

    The systematic E error is the object's (:meth:`Perturbation.bias`); the per-trial errors
    are the same ``n`` draws throughout, each component kept alone in turn.
    """
    from pegflex_lab.standin import COMPONENTS
    si = standin(name, geometry, perturbation, seed)
    bias = si.bias
    cp = density.best_cp(si.features)[None, :]
    draws = perturbation.sample(object_rng(seed, si.obj.object_id, EVALUATION), n)
    cases = [('youngs_modulus (systematic)', bias, np.zeros_like(draws))]
    for j, component in enumerate(COMPONENTS):
        keep = np.zeros(len(COMPONENTS))
        keep[j] = 1.0
        cases.append((component, 0.0, draws * keep))
    cases.append(('all', bias, draws))
    out: Dict[str, Any] = {'object': si.obj.object_id, 'bias': bias, 'n': n, 'rates': {}}
    for label, b, d in cases:
        if label.endswith('(systematic)'):
            d = d[:1]  # one deterministic trial: nothing varies between trials
        si.bias = b
        success, clearance = trials(si, cp, d)
        out['rates'][label] = Rate.of(success[:, 0], clearance[:, 0]).as_dict()
    si.bias = bias
    return out


# --- closing the loop -----------------------------------------------------------------------

@dataclass(frozen=True)
class Camera:
    """A side camera that sees the grasped object's centreline: ground truth plus noise."""

    points: int = 12            # [-] centreline points seen, uniform in arc length
    noise: float = 0.0003       # [m] standard deviation of each coordinate


def true_centreline(truth: Any, pitch: float, model: str = 'auto') -> Any:
    """Return the truth's centreline (s, x, z) [m], frame gripper, the gripper at ``pitch``."""
    from pegflex_model.beam import solve_beam
    if truth.centreline is not None:  # the independent truth: its own shape, never the beam
        return truth.centreline(pitch)
    angle = float(truth.draw[2])
    sol = solve_beam(truth.section, truth.material, float(pitch) + angle, model)
    c, si = math.cos(angle), math.sin(angle)   # the object is clamped pitched by angle
    return sol.s, c * sol.x - si * sol.z, si * sol.x + c * sol.z


def observe(truth: Any, camera: Camera, rng: np.random.Generator, model: str = 'auto'
            ) -> np.ndarray:
    """Return the seen centreline (points, 2) (x, z) [m], frame gripper, gripper level."""
    s_true, x_true, z_true = true_centreline(truth, 0.0, model)
    s = np.linspace(0.0, float(s_true[-1]), camera.points + 1)[1:]
    seen = np.column_stack([np.interp(s, s_true, x_true), np.interp(s, s_true, z_true)])
    return seen + rng.normal(0.0, camera.noise, seen.shape)


def shifted_section(section: Any, offset: float) -> Any:
    """
    Return the section of a grasp ``offset`` [m] deeper (> 0) or shallower, resampled.

    The fit's cheap form of what the stand-in's truth does exactly (the mesh sliced again at
    the deeper grasp, ``analyse_mesh``): the least-squares fit evaluates it many times per trial.
    """
    from pegflex_model.section import Section
    length = float(section.s[-1]) - offset
    s = np.linspace(0.0, length, len(section.s))
    return Section(s, np.interp(s + offset, section.s, section.area),
                   np.interp(s + offset, section.s, section.inertia), section.width,
                   section.thickness, section.shear_coefficient)


def fit_model(si: StandIn, seen: np.ndarray, model: str = 'auto',
              bounds: Tuple[Tuple[float, float], ...] = ((-0.5, 1.0), (-0.005, 0.005))
              ) -> Tuple[float, float, float]:
    """
    Fit the relative E error and the grasp offset [m] to a seen centreline (least squares).

    The model centreline at the same arc-length fractions as the camera's points, against the
    seen points; returns (e, offset, rms residual [m]).
    """
    from pegflex_model.beam import solve_beam
    from scipy.optimize import least_squares
    frac = np.linspace(0.0, 1.0, len(seen) + 1)[1:]

    def residual(p: np.ndarray) -> np.ndarray:
        section = shifted_section(si.section, float(p[1]))
        material = _scaled(si.material, float(p[0]))
        sol = solve_beam(section, material, 0.0, model)
        s = frac * float(sol.s[-1])
        return np.concatenate([np.interp(s, sol.s, sol.x) - seen[:, 0],
                               np.interp(s, sol.s, sol.z) - seen[:, 1]])

    lo = [bounds[0][0], bounds[1][0]]
    hi = [bounds[0][1], bounds[1][1]]
    fit = least_squares(residual, x0=[0.0, 0.0], bounds=(lo, hi), x_scale=[0.1, 0.001],
                        diff_step=[1e-3, 1e-3])
    rms = float(np.sqrt(np.mean(fit.fun ** 2)))
    return float(fit.x[0]), float(fit.x[1]), rms


def _scaled(material: Any, e: float) -> Any:
    from dataclasses import replace
    return replace(material, youngs_modulus=material.youngs_modulus * (1.0 + e))


@dataclass(frozen=True)
class Correction:
    """One insertion after the camera's correction."""

    success: bool
    clearance: float        # [m]
    e: float                # [-] fitted relative E error (against the catalogue's E)
    offset: float           # [m] fitted grasp offset
    model: Optional[StandIn]  # the remodelled object the cell planned with (None: refused)
    refused: str = ''       # why the cell could not plan the remodelled object ('' = it could)
    cp: Optional[np.ndarray] = None  # (3,) the cp queried for the remodelled object


def correct_and_insert(si: StandIn, density: Density, truth: Any, camera: Camera,
                       rng: np.random.Generator) -> Correction:
    """
    Observe the truth's sag, fit E and the grasp offset, remodel, query, plan and insert.

    The remodelled object keeps the cell's systematic error (the truth does not change); its
    features, cp, P0 and P1 come from the corrected grasp depth and E. When the remodelled
    object cannot be planned (no start pose levels its tip) or the density has no cp for its
    features, the cell does not insert: a failure, with the reason in ``refused``.
    """
    from pegflex_executor.trajectory import PlanningError
    from pegflex_learning.density import QueryError
    from pegflex_sim.evaluate import evaluate_fast
    model = si.nominal.beam_model
    seen = observe(truth, camera, rng, model)
    e, offset, _ = fit_model(si, seen, model)
    obj = si.obj
    try:
        corrected = StandIn(obj, si.geometry, si.settings, si.grasp_depth + offset,
                            _scaled(si.material, e), si.bias, si.truth_kind,
                            si.fem_settings, si._fem, si.task)
        cp = density.best_cp(corrected.features)
    except (PlanningError, QueryError) as exc:
        return Correction(False, 0.0, e, offset, None, str(exc))
    s, c = evaluate_fast(corrected.truth(truth.draw).prepared, cp[None, :])
    return Correction(bool(s[0]), float(c[0]), e, offset, corrected, cp=cp)


def closed_loop(density: Density, names: Sequence[str], geometry: Any, n: int = 200,
                perturbation: Perturbation = Perturbation(), camera: Camera = Camera(),
                seed: int = 0, bias: Optional[float] = None) -> Dict[str, Any]:
    """
    Insert with and without the camera's model correction, on the same perturbations.

    Without: the learned cp of the nominal model, planned from the nominal model. With: the
    camera's centreline fitted (E, grasp offset), the object remodelled at the corrected grasp
    depth and E (features, P0 and P1), its learned cp queried and planned from that model; both
    tried on the draw's truth. Also the error of the predicted tip position at the start pose
    P0 each plan starts from (where it matters: the tip must be levelled in front of the hole),
    model against truth, before and after the correction, over the trials the cell planned.
    """
    from pegflex_model.beam import solve_beam
    from pegflex_sim.evaluate import evaluate_fast
    out = {}
    for name in names:
        si = standin(name, geometry, perturbation, seed, bias)
        obj = si.obj
        cp0 = density.best_cp(si.features)
        draws = perturbation.sample(object_rng(seed, obj.object_id, EVALUATION), n)
        rng = object_rng(seed, obj.object_id, CAMERA_NOISE)
        results = np.zeros((n, 2), dtype=bool)
        clear = np.zeros((n, 2))
        errors = np.zeros((n, 4))
        tips = np.zeros((n, 2))
        refused = 0
        model = si.nominal.beam_model
        p0 = float(si.nominal.start[2])
        nominal = solve_beam(si.section, si.material, p0, model)
        for i, draw in enumerate(draws):
            truth = si.truth(draw)
            s, c = evaluate_fast(truth.prepared, cp0[None, :])
            results[i, 0], clear[i, 0] = s[0], c[0]
            fix = correct_and_insert(si, density, truth, camera, rng)
            results[i, 1], clear[i, 1] = fix.success, fix.clearance
            errors[i] = [fix.e, (1.0 + si.bias) * (1.0 + draw[0]) - 1.0, fix.offset, draw[1]]
            refused += bool(fix.refused)
            tips[i] = float('nan')
            if fix.model is not None:
                _, x, z = true_centreline(truth, p0, model)
                before = math.hypot(nominal.x[-1] - x[-1], nominal.z[-1] - z[-1])
                p1 = float(fix.model.nominal.start[2])
                fitted = solve_beam(fix.model.section, fix.model.material, p1, model)
                _, x, z = true_centreline(truth, p1, model)
                tips[i] = [before, math.hypot(fitted.x[-1] - x[-1], fitted.z[-1] - z[-1])]
        out[obj.object_id] = {
            'bias': si.bias,
            'without': Rate.of(results[:, 0], clear[:, 0]).as_dict(),
            'with': Rate.of(results[:, 1], clear[:, 1]).as_dict(),
            'tip_error_before_m': float(np.sqrt(np.nanmean(tips[:, 0] ** 2))),
            'tip_error_after_m': float(np.sqrt(np.nanmean(tips[:, 1] ** 2))),
            'refused': refused,
            'e_error_before': float(np.sqrt(np.mean(errors[:, 1] ** 2))),
            'e_error_after': float(np.sqrt(np.mean((errors[:, 0] - errors[:, 1]) ** 2))),
            'offset_error_before_m': float(np.sqrt(np.mean(errors[:, 3] ** 2))),
            'offset_error_after_m': float(np.sqrt(np.mean((errors[:, 2] - errors[:, 3]) ** 2))),
        }
    return {'objects': out, 'n': n, 'perturbation': perturbation.describe(),
            'camera': {'points': camera.points, 'noise_m': camera.noise}, 'seed': seed}


def dynamic_transfer(density: Density, names: Sequence[str], geometry: Any, n: int = 20,
                     links: int = 6, perturbation: Perturbation = Perturbation(), seed: int = 0,
                     camera: Camera = Camera()) -> Dict[str, Any]:
    """
    Judge the transfer's cps on the dynamic stand-in, paired with the quasi-static one.

    Per object inside the training range (:meth:`Density.inside`; the others are listed with
    ``inside`` False and no trials): the first ``n`` draws of the EVALUATION stream and the
    first ``n`` camera views of the CAMERA_NOISE stream, i.e. exactly the first ``n`` trials of
    :func:`transfer`. Each draw is judged for ``learned`` (the density's argmax, planned from
    the nominal model) and ``camera`` (the cp and plan of the camera-corrected model; a refused
    correction fails in both fidelities) by :func:`pegflex_lab.standin.evaluate_dynamic`
    (``links`` spring joints, the clamp driven along the plan) and by the quasi-static
    :meth:`StandIn.evaluate`.

    :return: ``{'objects': {id: {'inside', 'rates': {m: dynamic Rate}, 'static': {m:
        quasi-static Rate of the same draws}, 'agree': {m: outcomes equal}, 'trials': {m:
        per-draw lists}, 'seconds': mean s per dynamic trial}}, 'n', 'links', ...}``.
    """
    from pegflex_executor.trajectory import PlanningError
    from pegflex_learning.density import QueryError
    from pegflex_sim.evaluate import evaluate_fast
    from pegflex_lab.standin import evaluate_dynamic
    out = {}
    for name in names:
        si = standin(name, geometry, perturbation, seed)
        entry: Dict[str, Any] = {'inside': density.inside(si.features)}
        out[si.obj.object_id] = entry
        if not entry['inside']:
            continue
        try:
            learned: Optional[np.ndarray] = density.best_cp(si.features)
        except QueryError:
            learned = None
        draws = perturbation.sample(object_rng(seed, si.obj.object_id, EVALUATION), n)
        noise = object_rng(seed, si.obj.object_id, CAMERA_NOISE)
        methods = ('learned', 'camera')
        rows: Dict[str, Dict[str, list]] = {m: {'dynamic_success': [], 'dynamic_clearance_m': [],
                                                'static_success': [], 'static_clearance_m': []}
                                            for m in methods}
        seconds: List[float] = []
        for draw in draws:
            truth = si.truth(draw)
            fix = correct_and_insert(si, density, truth, camera, noise)
            plans = {'learned': (si, learned), 'camera': (fix.model, fix.cp)}
            for m in methods:
                model, cp = plans[m]
                if model is None or cp is None:  # the cell refused: no insertion
                    outcome = (False, 0.0, False, 0.0)
                else:
                    if m == 'camera':  # judged quasi-statically as transfer() judges it
                        static = (bool(fix.success), float(fix.clearance))
                    else:
                        ok_q, c_q = evaluate_fast(truth.prepared, cp[None, :])
                        static = (bool(ok_q[0]), float(c_q[0]))
                    start = time.monotonic()
                    try:
                        ok_d, c_d = evaluate_dynamic(model, cp, draw, links=links)
                    except PlanningError:  # no plan for this cp: the cell cannot insert
                        ok_d, c_d = False, 0.0
                    seconds.append(time.monotonic() - start)
                    outcome = (bool(ok_d), float(c_d)) + static
                for key, value in zip(('dynamic_success', 'dynamic_clearance_m',
                                       'static_success', 'static_clearance_m'), outcome):
                    rows[m][key].append(value)
        entry.update({
            'free_length_m': float(si.nominal.chain.free_length), 'bias': si.bias,
            'rates': {m: Rate.of(np.array(r['dynamic_success']),
                                 np.array(r['dynamic_clearance_m'])).as_dict()
                      for m, r in rows.items()},
            'static': {m: Rate.of(np.array(r['static_success']),
                                  np.array(r['static_clearance_m'])).as_dict()
                       for m, r in rows.items()},
            'agree': {m: int(np.sum(np.array(r['dynamic_success']) ==
                                    np.array(r['static_success']))) for m, r in rows.items()},
            'trials': rows, 'seconds': float(np.mean(seconds)) if seconds else float('nan'),
            'dynamic_trials': len(seconds)})
    return {'objects': out, 'n': n, 'links': links, 'perturbation': perturbation.describe(),
            'seed': seed}


__all__ = ['Camera', 'closed_loop', 'correct_and_insert', 'Correction', 'Density',
           'dynamic_transfer', 'EXACT', 'fit_model', 'observe', 'Rate', 'sample_cps',
           'sensitivity', 'transfer', 'two_step', 'wilson']
