"""Where a policy's denoiser errs: the error per diffusion step, and samplers that switch denoisers between steps.

Two policies trained on the same data with the same colored noise (colored-MSE and the literal colored-CM arm)
can have nearly the same noise-prediction error on held-out windows *averaged over the training steps* t ~ U{0..N-1}
and very different closed-loop scores. The average hides where the errors sit: the noise error is largest at small
t (where eta is hard to infer from x_t and barely matters), while what the sampler builds the chunk from is the
clean-chunk estimate

    x0_hat = (x_t - sqrt(1 - abar_t) eta_hat) / sqrt(abar_t)                    (DDPM, Ho et al. 2020, eq. 15)

whose error is sqrt((1 - abar_t) / abar_t) times the noise error: large at the first (noisiest) steps of the
chain. `error_by_step` measures both errors at each step the sampler visits, per eigenmode of the Matérn Gram K
(the Cameron-Martin loss weights mode k by 1 / lambda_k, so it spends the least effort on the top modes, which
carry the chunk's shape). `SwitchedPolicy` is the interventional test: one denoiser for the early steps, another
for the late ones, evaluated in closed loop.
"""
from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Sequence

import numpy as np
import torch

from ..diffusion import NoiseSchedule, ddim_timesteps, predict_x0, q_sample
from ..experiments.artifacts import cached
from ..experiments.canary import OK_STATUSES, experiment as recorded_experiment, record as record_canary
from ..experiments.config import ExperimentConfig
from ..experiments.machine import describe, same_arithmetic
from ..experiments.recorded import read_provenance, status, write_provenance
from ..kernels import matern_gram, time_grid
from ..paths import repo_root, results_root
from .arms import COLORED_CM, COLORED_MSE
from .evaluate import PushTEvalConfig, evaluate
from .policy import DiffusionPolicy, load_policy, policy_factory
from .study import parse_sampler
from .train import PolicyTrainConfig, load_demonstrations, split_episodes, validation_draw
from .window_dataset import PushTWindowDataset


def eigenbasis(pred_horizon: int, length_scale: float, nu: float = 1.5, variance: float = 1.0):
    """Eigenvalues (descending) and eigenvectors (columns) of the Matérn Gram K on t_i = i / (t_p - 1)."""
    K = matern_gram(time_grid(pred_horizon), nu=nu, length_scale=length_scale, variance=variance)
    lam, U = np.linalg.eigh(K)
    order = np.argsort(lam)[::-1]
    return lam[order], U[:, order]


def validation_windows(cfg: PolicyTrainConfig, data: dict | None = None) -> PushTWindowDataset:
    """The held-out windows of `cfg`'s train / validation split (the episodes training never saw)."""
    data = load_demonstrations(cfg.dataset) if data is None else data
    ends = np.asarray(data["episode_ends"])
    _, val_eps = split_episodes(len(ends), cfg.n_val_episodes, cfg.n_demos, cfg.split_seed)
    return PushTWindowDataset(data["states"], data["actions"], ends, val_eps, obs_horizon=cfg.obs_horizon,
                              pred_horizon=cfg.pred_horizon, action_horizon=cfg.action_horizon)


@torch.no_grad()
def error_by_step(policy: DiffusionPolicy, cfg: PolicyTrainConfig, steps: Sequence[int] | None = None,
                  data: dict | None = None, seed: int = 1, n_windows: int | None = None) -> dict:
    """Noise and clean-chunk errors of `policy` on the validation windows of `cfg`, at each diffusion step in `steps`.

    At every step t the same validation windows x0 (normalized, `train.validation_draw`) are noised with a fresh
    draw of the policy's own noise (generator seeded with `seed`), x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eta,
    and the policy predicts eta_hat. Returned (arrays of shape (n_steps,) unless noted):

    - 'steps': the steps (default: the 10-step DDIM sampler's, 90, 80, ..., 0);
    - 'noise_mse': ``E |eta_hat - eta|^2`` per entry;
    - 'x0_mse': ``E |x0_hat - x0|^2`` per entry, x0_hat clipped to [-clip_sample, clip_sample] as the sampler does;
    - 'x0_mode_mse' (n_steps, t_p): E <u_k, x0_hat - x0>^2 per eigenmode u_k of K (largest lambda first; mean
      over windows and the 2 action channels), and 'x0_top3' / 'x0_rest': its mean over the top 3 / other modes;
    - 'lam': the eigenvalues of K (the config's length scale; the same basis for white-noise policies).
    """
    obs, x0, _, _ = validation_draw(cfg, policy, validation_windows(cfg, data))
    if n_windows is not None:
        if n_windows < 1:
            raise ValueError(f"n_windows must be >= 1, got {n_windows}")
        obs, x0 = obs[:n_windows], x0[:n_windows]
    N = policy.schedule.num_train_timesteps
    steps = ddim_timesteps(policy.schedule, 10) if steps is None else [int(s) for s in steps]
    bad = [s for s in steps if not 0 <= s < N]
    if bad:
        raise ValueError(f"steps must lie in [0, {N - 1}] (num_train_timesteps = {N}), got {bad}")
    lam, U = eigenbasis(cfg.pred_horizon, policy.spec.length_scale, policy.spec.nu, policy.spec.variance)
    U = torch.as_tensor(U, dtype=torch.float32)
    clip = policy.spec.clip_sample
    g = torch.Generator().manual_seed(int(seed))
    policy.eval()
    noise_mse, x0_mse, modes = [], [], []
    for t in steps:
        tt = torch.full((len(x0),), t, dtype=torch.long)
        eta = policy.noise.sample(x0.shape, generator=g)
        xt, _ = q_sample(x0, tt, policy.noise, policy.schedule, eta=eta)
        eh = torch.cat([policy.eps(xt[i:i + 512], tt[i:i + 512], obs[i:i + 512]) for i in range(0, len(x0), 512)])
        x0h = predict_x0(xt, eh, t, policy.schedule)
        x0h = x0h.clamp(-clip, clip) if clip else x0h
        e = x0h - x0
        noise_mse.append(float(((eh - eta) ** 2).mean()))
        x0_mse.append(float((e ** 2).mean()))
        modes.append((torch.einsum("tk,btc->bkc", U, e) ** 2).mean((0, 2)).numpy())
    modes = np.asarray(modes)
    return dict(steps=np.asarray(steps), noise_mse=np.asarray(noise_mse), x0_mse=np.asarray(x0_mse),
                x0_mode_mse=modes, x0_top3=modes[:, :3].mean(1), x0_rest=modes[:, 3:].mean(1), lam=lam)


class SwitchedPolicy(DiffusionPolicy):
    """A policy whose sampler uses `early`'s denoiser at the steps t >= `switch_t` and `late`'s below.

    Both policies must share the noise (so the chain's x_T and reverse noise are right for both), the horizons and
    the normalizers (so x_t means the same chunk to both); the sampler settings are `late`'s. Everything else
    (predict_action, reset, the evaluator protocol) is DiffusionPolicy's.
    """

    def __init__(self, early: DiffusionPolicy, late: DiffusionPolicy, switch_t: int):
        super().__init__(late.spec)
        N = late.spec.num_train_timesteps
        if not 0 <= int(switch_t) <= N:
            raise ValueError(f"switch_t must lie in [0, {N}] (num_train_timesteps), got {switch_t}")
        keys = ("noise", "length_scale", "variance", "nu", "obs_horizon", "pred_horizon", "action_horizon",
                "num_train_timesteps")
        diff = [k for k in keys if getattr(early.spec, k) != getattr(late.spec, k)]
        if diff:
            raise ValueError("early and late policies must share " + ", ".join(
                f"{k} (early {getattr(early.spec, k)!r} vs late {getattr(late.spec, k)!r})" for k in diff))
        for name in ("obs_normalizer", "action_normalizer"):
            a, b = getattr(early, name), getattr(late, name)
            if not (torch.equal(a.lo, b.lo) and torch.equal(a.hi, b.hi)):
                raise ValueError(f"early and late policies have different {name} ranges (trained on other data)")
        # the sampler reads only the normalizers and the noise of this wrapper; the denoisers are early's and late's
        self.obs_normalizer.load_state_dict(late.obs_normalizer.state_dict())
        self.action_normalizer.load_state_dict(late.action_normalizer.state_dict())
        self.model = self._frozen_model = None
        self.early, self.late, self.switch_t = early.eval(), late.eval(), int(switch_t)

    def _switched(self, early_eps, late_eps, x: torch.Tensor, t: torch.Tensor, obs_norm: torch.Tensor):
        hi = t >= self.switch_t
        if bool(hi.all()):
            return early_eps(x, t, obs_norm)
        out = late_eps(x, t, obs_norm)
        if bool(hi.any()):
            out[hi] = early_eps(x[hi], t[hi], obs_norm[hi])
        return out

    def eps(self, x: torch.Tensor, t: torch.Tensor, obs_norm: torch.Tensor) -> torch.Tensor:
        return self._switched(self.early.eps, self.late.eps, x, t, obs_norm)

    def sampling_eps(self, x: torch.Tensor, t: torch.Tensor, obs_norm: torch.Tensor) -> torch.Tensor:
        return self._switched(self.early.sampling_eps, self.late.sampling_eps, x, t, obs_norm)

    def extra_repr(self) -> str:
        return f"switch_t={self.switch_t} (early for t >= switch_t)"


def _load_switched(early_path: str, late_path: str, switch_t: int, sampler, num_inference_steps, ddim_eta):
    early = load_policy(early_path, sampler, num_inference_steps, ddim_eta)
    late = load_policy(late_path, sampler, num_inference_steps, ddim_eta)
    return SwitchedPolicy(early, late, switch_t)


def switched_factory(early_path, late_path, switch_t: int, sampler: str | None = None,
                     num_inference_steps: int | None = None, ddim_eta: float | None = None):
    """A picklable zero-argument factory of `SwitchedPolicy` from two policy files (for `evaluate.evaluate`)."""
    return functools.partial(_load_switched, str(early_path), str(late_path), int(switch_t), sampler,
                             num_inference_steps, ddim_eta)


# ------------------------------------------------------------------------------------- the switch study
@dataclass(frozen=True)
class SwitchStudyConfig(ExperimentConfig):
    """Closed-loop scores of switched samplers between two shipped policies (`results/pusht/weights/`).

    For each switch step s in `switch_steps` two policies are evaluated: `arm_a` for t >= s then `arm_b` ('a->b'),
    and the reverse ('b->a'), with the study's evaluation protocol (the same seeds, `n_episodes` episodes scored
    over `max_steps` steps, the headline sampler), and so is each arm alone: the pure arms every switched sampler
    is paired with, from the same evaluator. The episodes of a worker run in lockstep, `batch_size` at a time
    (`evaluate.PushTEvalConfig.batch_size`; 1: one by one): about four times faster than one by one, and the same
    episodes up to the batched network's rounding (which can part a rollout near a contact), so a switched sampler
    and its pure arms are always scored by the same evaluator.
    """

    arm_a: str = COLORED_CM.name
    arm_b: str = COLORED_MSE.name
    switch_steps: tuple = (20, 10)
    n_episodes: int = 50
    max_steps: int = 300
    sampler: str = "ddim10-eta1"
    n_workers: int = 2
    batch_size: int = 25  # episodes in lockstep per worker: half of the 50 on each of the two workers
    SIZES: ClassVar[dict] = {"ci": dict(switch_steps=(10,), n_episodes=2, max_steps=24),
                             "book": {}, "full": dict(switch_steps=(80, 60, 40, 30, 20, 10)), "paper": {}}

    def __post_init__(self):
        if not self.switch_steps:
            raise ValueError("switch_steps must name at least one step")
        if not 1 <= self.n_episodes <= 10_000:
            raise ValueError(f"n_episodes must lie in [1, 10000], got {self.n_episodes}")
        if not 1 <= self.batch_size <= 10_000:
            raise ValueError(f"batch_size must lie in [1, 10000], got {self.batch_size}")


def _file_sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def switch_study(cfg: SwitchStudyConfig, weights_dir: str | Path | None = None) -> dict:
    """Run (through the artifact cache, keyed also on the weight files' hashes) every switched sampler of `cfg`.

    Returns {'runs': [{'order': 'a->b' | 'b->a', 'early', 'late', 'switch_t', 'score', 'success_rate',
    'max_reward' (n_episodes,)}], 'pure': {arm: max_reward (n_episodes,)} (each arm alone), 'config'}.
    `weights_dir` defaults to the recorded study's weights.
    """
    wdir = Path(weights_dir) if weights_dir is not None else results_root() / "pusht" / "weights"
    paths = {a: wdir / f"{a}.pt" for a in (cfg.arm_a, cfg.arm_b)}
    for a, p in paths.items():
        if not p.exists():
            raise FileNotFoundError(f"no shipped weights for arm {a!r} at {p} (record the PushT study first)")
    sp = parse_sampler(cfg.sampler)
    key = {"config": json.loads(cfg.to_json()), "weights": {a: _file_sha(p) for a, p in paths.items()}}

    ecfg = PushTEvalConfig(n_episodes=cfg.n_episodes, max_steps=cfg.max_steps, n_workers=cfg.n_workers,
                           batch_size=cfg.batch_size)

    def compute(work: Path) -> dict:
        runs, arrays = [], {}
        for a in (cfg.arm_a, cfg.arm_b):  # the pure arms, by the same evaluator as the switched samplers
            r = evaluate(policy_factory(paths[a], sp["sampler"], sp["num_inference_steps"], sp["ddim_eta"]), ecfg,
                         desc=f"{a} alone")
            arrays[f"pure/{a}/max_reward"] = np.asarray(r["max_reward"], float)
        for s in cfg.switch_steps:
            for order, (e, l) in (("a->b", (cfg.arm_a, cfg.arm_b)), ("b->a", (cfg.arm_b, cfg.arm_a))):
                r = evaluate(switched_factory(paths[e], paths[l], s, sp["sampler"], sp["num_inference_steps"],
                                              sp["ddim_eta"]), ecfg, desc=f"{e} for t >= {s}, then {l}")
                runs.append(dict(order=order, early=e, late=l, switch_t=int(s), score=float(r["mean_score"]),
                                 success_rate=float(r["success_rate"])))
                arrays[f"{order}/{s}/max_reward"] = np.asarray(r["max_reward"], float)
        return {"runs": runs, **arrays}

    res = cached("pusht_switch_study", key, compute, inputs=paths.values())
    for r in res["runs"]:
        r["max_reward"] = np.asarray(res[f"{r['order']}/{r['switch_t']}/max_reward"])
    pure = {a: np.asarray(res[f"pure/{a}/max_reward"]) for a in (cfg.arm_a, cfg.arm_b)}
    return {"runs": res["runs"], "pure": pure, "config": cfg, "weights": key["weights"],
            "wall_s": res["_meta"]["wall_s"]}


SWITCH_EXPERIMENT = "pusht_switch"


def record_switch_study(cfg: SwitchStudyConfig, profile: str = "full") -> Path:
    """Run `switch_study(cfg)` and write ``results/pusht_switch/`` (runs.json with per-episode rewards, provenance
    naming the weight files' hashes); returns the folder."""
    res = switch_study(cfg)
    out = results_root() / SWITCH_EXPERIMENT
    out.mkdir(parents=True, exist_ok=True)
    runs = [dict(r, max_reward=np.asarray(r["max_reward"]).tolist()) for r in res["runs"]]
    pure = {a: np.asarray(v).tolist() for a, v in res["pure"].items()}
    (out / "runs.json").write_text(json.dumps({"profile": profile, "config": json.loads(cfg.to_json()),
                                               "weights": res["weights"], "runs": runs, "pure": pure}, indent=1))
    exp = recorded_experiment(SWITCH_EXPERIMENT)
    write_provenance(SWITCH_EXPERIMENT, cfg, exp.produced_by, res["wall_s"], inputs=exp.input_paths(repo_root()),
                     profile=profile, weights=res["weights"])
    record_canary(SWITCH_EXPERIMENT)
    return out


def config_from_dict(d: dict) -> SwitchStudyConfig:
    """A `SwitchStudyConfig` back from its recorded plain-data form (`to_dict` / `to_json`)."""
    return SwitchStudyConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k != "__class__"})


def recorded_switch_study() -> dict | None:
    """The recorded switch study as `switch_study` returns it, plus 'standing' (`experiments.recorded.status`:
    current, verified by its canary, or stale) and 'stale' (not current nor verified, or the shipped weights
    changed since), or None if none is recorded."""
    p = results_root() / SWITCH_EXPERIMENT / "runs.json"
    if not p.exists():
        return None
    d = json.loads(p.read_text())
    cfg = config_from_dict(d["config"])
    wdir = results_root() / "pusht" / "weights"
    now = {a: _file_sha(wdir / f"{a}.pt") for a in d["weights"] if (wdir / f"{a}.pt").exists()}
    runs = [dict(r, max_reward=np.asarray(r["max_reward"], float)) for r in d["runs"]]
    pure = {a: np.asarray(v, float) for a, v in d["pure"].items()}
    standing = status(SWITCH_EXPERIMENT)
    stale = now != d["weights"] or standing["status"] not in OK_STATUSES
    machine = (read_provenance(SWITCH_EXPERIMENT) or {}).get("machine")
    return {"runs": runs, "pure": pure, "config": cfg, "weights": d["weights"], "stale": stale,
            "standing": standing, "profile": d["profile"], "machine": machine}


def agreement_with_recorded(live: dict, recorded: dict, level: float = 0.95) -> dict:
    """Whether a live `switch_study` reproduces the recorded one (`recorded_switch_study`), at the level each holds.

    Every switched sampler with the same order and switch step, and each pure arm, is matched. On the recording
    machine (`experiments.machine.same_arithmetic`) the episodes must be the same, bit for bit. On another machine
    a closed-loop rollout is chaotic: a last-bit difference in one action can move an episode's reward anywhere,
    so episodes are not compared; the means are, as the claim is made: the paired difference of each matched
    sampler (same seeds) must lie within its confidence interval at family-wise `level` over all matches
    (Bonferroni: z = Phi^-1(1 - (1 - level) / (2 m)) for m matches). Returns 'agree', 'same_machine', 'n_matched',
    'largest_episode_difference', 'largest_z' (``|mean| / s.e.``; 0 where both are 0), 'z_limit' and a one-line
    'detail'."""
    from scipy.stats import norm

    if not 0 < level < 1:
        raise ValueError(f"level = {level}; expected a number in (0, 1)")
    pairs = [(r["max_reward"], q["max_reward"]) for r in live["runs"] for q in recorded["runs"]
             if (r["order"], r["switch_t"]) == (q["order"], q["switch_t"])]
    pairs += [(live["pure"][a], recorded["pure"][a]) for a in live["pure"] if a in recorded["pure"]]
    same = same_arithmetic(recorded.get("machine"))
    if not pairs:
        return {"agree": False, "same_machine": same, "n_matched": 0, "largest_episode_difference": float("nan"),
                "largest_z": float("nan"), "z_limit": float("nan"), "detail": "no matching sampler in both runs"}
    dev = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in pairs)
    z_limit = float(norm.ppf(1 - (1 - level) / (2 * len(pairs))))
    zs = []
    for a, b in pairs:
        m, se = paired_difference(a, b)
        zs.append(0.0 if m == 0 else (abs(m) / se if se > 0 else float("inf")))
    z = max(zs)
    if same:
        agree = dev == 0.0
        how = f"the recording machine: every episode must be the same; largest per-episode difference {dev:.2e}"
    else:
        agree = z <= z_limit
        how = (f"another machine ({describe(recorded.get('machine'))} recorded it): episodes are chaotic and not "
               f"compared (largest per-episode difference {dev:.2f}); largest |mean difference| / s.e. {z:.2f}, "
               f"limit {z_limit:.2f} ({level:.0%} family-wise over {len(pairs)} samplers)")
    return {"agree": agree, "same_machine": same, "n_matched": len(pairs), "largest_episode_difference": dev,
            "largest_z": z, "z_limit": z_limit, "detail": f"{len(pairs)} samplers in both runs, on {how}"}


def paired_difference(a, b) -> tuple[float, float]:
    """Mean and standard error of the per-episode difference a - b (the same evaluation seeds in both)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim != 1 or a.shape != b.shape or len(a) < 2:
        raise ValueError(f"need two equal-length 1-D arrays of >= 2 episodes, got shapes {a.shape}, {b.shape}")
    d = a - b
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d)))


def switch_table(res: dict, num_inference_steps: int = 10) -> list[dict]:
    """Rows of the switch study with its pure arms (``res['pure']``, the same evaluator's episodes of each arm
    alone) as reference: for each order and switch step, the number of sampler steps given to the early denoiser
    ('n_early'), score, success rate, and the paired difference (mean, s.e.) to each pure arm alone,
    'vs' = {arm: (d, se)}; 'diff_vs_late' / 'diff_se' repeat the one to the late arm; 'late_score' is the late arm's
    score alone. Differences are NaN with fewer than two episodes."""
    steps = ddim_timesteps(NoiseSchedule(100), num_inference_steps)
    pure = res["pure"]
    nan = (float("nan"), float("nan"))
    rows = []
    for r in res["runs"]:
        n = len(r["max_reward"])
        vs = {a: paired_difference(r["max_reward"], ref) if n >= 2 else nan for a, ref in pure.items()}
        rows.append(dict(r, n_early=sum(t >= r["switch_t"] for t in steps), vs=vs, diff_vs_late=vs[r["late"]][0],
                         diff_se=vs[r["late"]][1], late_score=float(np.mean(pure[r["late"]]))))
    return rows


def damage_shares(rows: list[dict], bad: str, good: str, n_steps: int = 10) -> list[dict]:
    """The share of the score gap (good alone - bad alone) that each switched sampler of `switch_table` loses.

    For a row giving `bad` the last k steps (`good` before) or the first k steps (`good` after), share =
    (score of good alone - score of the row) / (score of good alone - score of bad alone): 0 = no loss, 1 = as bad as
    `bad` alone. Returned per row: 'where' ('last' | 'first'), 'k' (steps given to `bad`), 'share', 'share_se' (the
    paired s.e. of the row's difference to `good`, divided by the gap), sorted by where and k.
    """
    out = []
    for r in rows:
        if {r["early"], r["late"]} != {bad, good}:
            continue
        d_good, se = r["vs"][good]
        d_bad, _ = r["vs"][bad]
        gap = d_bad - d_good  # (row - bad) - (row - good) = good alone - bad alone, from the same episodes
        where, k = ("first", r["n_early"]) if r["early"] == bad else ("last", n_steps - r["n_early"])
        out.append(dict(where=where, k=k, share=-d_good / gap if gap else float("nan"),
                        share_se=se / abs(gap) if gap else float("nan"), row=r))
    return sorted(out, key=lambda x: (x["where"], x["k"]))


@torch.no_grad()
def denoiser_gap(a: DiffusionPolicy, b: DiffusionPolicy, cfg: PolicyTrainConfig, data: dict | None = None,
                 n_windows: int = 512, seed: int = 0) -> dict:
    """How differently two denoisers estimate the clean chunk on the chain's own states and on forward samples.

    Policy `a`'s deterministic 10-step DDIM chain runs from validation observations (`cfg`'s split); at each of its
    states x_t both denoisers give x0_hat, and the mean squared difference per mode of K is taken ('chain'). The
    same at q(x_t | x0) samples of the demonstrated chunks ('forward'). Returns per step: 'steps', 'chain_top3',
    'chain_rest', 'forward_top3', 'forward_rest' (mean over the top 3 / other modes).
    """
    ds = validation_windows(cfg, data)
    idx = torch.randperm(len(ds), generator=torch.Generator().manual_seed(seed))[:n_windows]
    obs = ds.obs[idx]
    obs_n = a.obs_normalizer.normalize(obs)
    x0 = a.action_normalizer.normalize(ds.action[idx])
    lam, U = eigenbasis(cfg.pred_horizon, a.spec.length_scale, a.spec.nu, a.spec.variance)
    U = torch.as_tensor(U, dtype=torch.float32)
    clip = a.spec.clip_sample

    def gap(xt, t):
        tt = torch.full((len(xt),), int(t), dtype=torch.long)
        ea_ = predict_x0(xt, a.eps(xt, tt, obs_n), int(t), a.schedule)
        eb = predict_x0(xt, b.eps(xt, tt, obs_n), int(t), b.schedule)
        if clip:
            ea_, eb = ea_.clamp(-clip, clip), eb.clamp(-clip, clip)
        m = (torch.einsum("tk,btc->bkc", U, ea_ - eb) ** 2).mean((0, 2)).numpy()
        return m[:3].mean(), m[3:].mean()

    res = {k: [] for k in ("chain_top3", "chain_rest", "forward_top3", "forward_rest")}
    g = torch.Generator().manual_seed(seed + 1)
    chain = a.sample(obs.numpy(), generator=torch.Generator().manual_seed(seed), sampler="ddim",
                     num_inference_steps=10, return_chain=True)
    for k, t in enumerate(chain["t"]):
        c3, cr = gap(torch.as_tensor(chain["x"][k]), t)
        xq, _ = q_sample(x0, torch.full((len(x0),), int(t), dtype=torch.long), a.noise, a.schedule, generator=g)
        f3, fr = gap(xq, t)
        for key, v in zip(res, (c3, cr, f3, fr)):
            res[key].append(float(v))
    return dict(steps=np.asarray(chain["t"]), **{k: np.asarray(v) for k, v in res.items()})
