"""What a trained PushT policy needs besides its weights (`PolicySpec`, saved with them as JSON), the state and
action dimensions of the task, and the arm's noise (`make_noise`)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from ..noise import COVARIANCES, GaussianNoise, NoiseSpec, noise_law
from .kinds import ENCODERS, OBSERVATIONS

OBS_DIM = 5  # [agent_x, agent_y, block_x, block_y, block_angle]
ACTION_DIM = 2  # commanded agent position
ACTION_LOW, ACTION_HIGH = 0.0, 512.0  # the workspace (PushT's action space)
OBS_LIMIT = 1.0e6  # |observation| beyond this (px; the arena is 512 wide) is refused: no PushT state is there

NOISE_KINDS = tuple(COVARIANCES)  # the covariance families of `noise`
SAMPLERS = ("ddpm", "ddim")
PREDICTIONS = ("eta", "xi")  # what the network outputs: the (colored) noise itself, or its white draw


@dataclass(frozen=True)
class PolicySpec:
    """What a trained policy needs besides its weights (saved with them as JSON).

    Parameters
    ----------
    noise
        'white' (standard DDPM) or 'colored' (Matérn-nu over the pred_horizon chunk on t_i = i/(t_p-1), with
        `length_scale` and `variance`; the reverse sampler uses the same noise).
    down_dims, diffusion_step_embed_dim, kernel_size
        the ConditionalUnet1D.
    num_train_timesteps
        the squaredcos_cap_v2 schedule length (100, as DP).
    sampler
        'ddpm' (all training steps) or 'ddim' with `num_inference_steps` and `ddim_eta` (0: deterministic,
        the reverse noise enters only through x_T; 1: DDPM's posterior variance on the strided steps, a stochastic
        sampler that draws the arm's reverse noise at every step, substitution III at a tenth of DDPM's cost).
    clip_sample
        x0_hat is clipped to [-clip_sample, clip_sample] in every reverse step (DP: 1.0; 0: not clipped).
    prediction
        'eta' (default, the paper's literal parameterization: the network outputs the noise eta_hat) or
        'xi' (the network outputs a white xi_hat and eta_hat = L xi_hat, a fixed linear output layer). By the
        whitening identity ||L^{-1}(eta_hat - eta)||^2 = ||xi_hat - xi||^2 (eta = L xi), the Cameron-Martin loss
        of the 'xi' parameterization is the plain MSE on xi: the same minimiser, but the output-space Hessian is
        the identity instead of C^{-1} (condition number 1 instead of lambda_max / lambda_min ~ 1,700 for
        t_p = 16, l = 0.3). With white noise both are the same model.
    obs
        what the policy observes (`pusht.observations`): 'state' (the 5 numbers; the default) or 'image'
        (image_size x image_size RGB frames of gym-pusht's camera and the agent's position, the paper's setting).
        An image policy encodes each frame with `encoder` ('small-cnn' or 'resnet18', `nets.vision`) to
        `feature_dim` features, centre-cropped to `crop_size` (random crops in training), trained end to end.
    """

    obs_horizon: int = 2
    pred_horizon: int = 16
    action_horizon: int = 8
    noise: str = "white"
    length_scale: float = 0.3
    variance: float = 1.0
    nu: float = 1.5
    down_dims: tuple = (32, 64, 128)
    diffusion_step_embed_dim: int = 32
    kernel_size: int = 5
    num_train_timesteps: int = 100
    sampler: str = "ddpm"
    num_inference_steps: int = 100
    ddim_eta: float = 0.0
    clip_sample: float = 1.0
    prediction: str = "eta"
    obs: str = "state"
    encoder: str = "small-cnn"
    image_size: int = 96
    crop_size: int = 84
    feature_dim: int = 64
    meta: dict = field(default_factory=dict)  # free plain data (e.g. the training config)

    def __post_init__(self):
        if isinstance(self.down_dims, (str, bytes)) or not hasattr(self.down_dims, "__iter__"):
            raise ValueError(f"down_dims must be a list of channel widths, got {self.down_dims!r}")
        object.__setattr__(self, "down_dims", tuple(int(d) for d in self.down_dims))
        # sizes bounded so that a spec from a file cannot ask a 2-core machine for more memory than it has
        for name, lo, hi in (("obs_horizon", 1, 64), ("pred_horizon", 1, 256), ("action_horizon", 1, 256),
                             ("diffusion_step_embed_dim", 1, 4096), ("kernel_size", 1, 15),
                             ("num_train_timesteps", 1, 10_000), ("num_inference_steps", 1, 10_000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        if not 1 <= len(self.down_dims) <= 6 or not all(1 <= d <= 4096 for d in self.down_dims):
            raise ValueError(f"down_dims must be 1 to 6 widths in [1, 4096], got {list(self.down_dims)}")
        if self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd (the convolutions keep the horizon), got {self.kernel_size}")
        for name in ("length_scale", "variance", "nu"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < float("inf"):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        # x0_hat is clipped to [-clip_sample, clip_sample] (0: not clipped): a negative bound would pin every
        # chunk to it, and NaN would pass every comparison
        c = self.clip_sample
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not 0 <= c <= float("inf"):
            raise ValueError(f"clip_sample must be a number in [0, inf] (0: no clipping), got {c!r}")
        if self.obs not in OBSERVATIONS:
            raise ValueError(f"obs must be one of {OBSERVATIONS}, got {self.obs!r}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {ENCODERS}, got {self.encoder!r}")
        for name, lo, hi in (("image_size", 16, 512), ("crop_size", 8, self.image_size), ("feature_dim", 1, 4096)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        if self.noise not in NOISE_KINDS:
            raise ValueError(f"noise must be one of {NOISE_KINDS}, got {self.noise!r}")
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ValueError(f"num_inference_steps must lie in [1, num_train_timesteps={self.num_train_timesteps}], "
                             f"got {self.num_inference_steps}")
        if not 0.0 <= self.ddim_eta <= 1.0:
            raise ValueError(f"ddim_eta must lie in [0, 1], got {self.ddim_eta!r}")
        if not 1 <= self.obs_horizon <= self.pred_horizon:
            raise ValueError(f"obs_horizon must lie in [1, pred_horizon={self.pred_horizon}], got {self.obs_horizon}")
        if not 1 <= self.action_horizon <= self.pred_horizon - self.obs_horizon + 1:
            raise ValueError(f"action_horizon must lie in [1, pred_horizon - obs_horizon + 1 = "
                             f"{self.pred_horizon - self.obs_horizon + 1}], got {self.action_horizon}")

    def to_dict(self) -> dict:
        """The spec as JSON data; a state policy's omits the image fields (its files predate them)."""
        d = dataclasses.asdict(self)
        d["down_dims"] = list(self.down_dims)
        if self.obs == "state":
            for name in IMAGE_FIELDS:
                if d[name] == _DEFAULTS[name]:
                    del d[name]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PolicySpec":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown PolicySpec field(s) {sorted(unknown)}")
        return cls(**d)


IMAGE_FIELDS = ("obs", "encoder", "image_size", "crop_size", "feature_dim")
_DEFAULTS = {f.name: f.default for f in dataclasses.fields(PolicySpec)}


def make_noise(spec: PolicySpec) -> GaussianNoise:
    """The forward (and reverse) noise of an arm: `WhiteNoise` or `ColoredNoise` over the prediction horizon."""
    return noise_law(NoiseSpec(spec.noise, spec.pred_horizon, spec.length_scale, spec.variance, spec.nu))
