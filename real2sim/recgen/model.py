"""RecGen stage 1 (the paper; README "The RecGen reconstructor"): a sparse-structure VAE and a flow
transformer that denoises the shape latent and one pose token per view jointly, conditioned on image +
mask + pointmap features.

Shapes (B batch, V views, R occupancy resolution, r = R/4, C latent channels, S crop size):
- occupancy (B, 1, R, R, R) ↔ latent (B, C, r, r, r)
- condition: rgb (B, V, 3, S, S) in [0, 1], mask (B, V, 1, S, S), pointmap (B, V, 3, S, S) normalised
- pose tokens (B, V, 10), z-scored (see pose.py)
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import torch
from torch import nn

from real2sim.recgen.pose import POSE_DIM


@dataclasses.dataclass(frozen=True)
class RecGenConfig:
    name: str = "cpu-small"
    resolution: int = 16
    """Occupancy grid side R (the paper: 64)."""
    latent_channels: int = 8
    crop: int = 64
    """Side of the square image / mask / pointmap crop [px]."""
    width: int = 128
    depth: int = 4
    heads: int = 4
    max_views: int = 2
    cond_dropout: float = 0.1
    second_view_dropout: float = 0.33
    pose_loss_weight: float = 0.01
    """α of L = L_CFM(S) + α·L_CFM(T) (the paper: 0.01)."""
    appearance_depth: int = 3
    """Stage-2 (appearance) transformer blocks; its width is `width`."""
    dinov2: str | None = None
    """Local path of a transformers DINOv2 checkpoint (e.g. facebook/dinov2-small saved with
    `save_pretrained`): the frozen image encoder. None: a small CNN trained from scratch."""

    @property
    def latent_side(self) -> int:
        return self.resolution // 4


CONFIGS = {
    # α = 1: at 2.5–10 k samples and minutes of training the paper's 0.01 leaves the pose token
    # untrained (held-out rotations stay at chance); the shape latent is learnt either way.
    "cpu-small": RecGenConfig(pose_loss_weight=1.0),
    "gpu-paper": RecGenConfig(name="gpu-paper", resolution=64, crop=224, width=1024, depth=24, heads=16),
}


# ------------------------------------------------------------------------------------ VAE


class StructureVAE(nn.Module):
    """3D-conv VAE: occupancy R³ → latent (R/4)³ × C → occupancy logits R³."""

    def __init__(self, cfg: RecGenConfig):
        super().__init__()
        c = cfg.latent_channels
        self.encoder = nn.Sequential(
            nn.Conv3d(1, 32, 3, padding=1), nn.SiLU(),
            nn.Conv3d(32, 64, 4, stride=2, padding=1), nn.SiLU(),
            nn.Conv3d(64, 64, 4, stride=2, padding=1), nn.SiLU(),
            nn.Conv3d(64, 2 * c, 3, padding=1),
        )
        self.decoder = nn.Sequential(
            nn.Conv3d(c, 64, 3, padding=1), nn.SiLU(),
            nn.ConvTranspose3d(64, 64, 4, stride=2, padding=1), nn.SiLU(),
            nn.ConvTranspose3d(64, 32, 4, stride=2, padding=1), nn.SiLU(),
            nn.Conv3d(32, 1, 3, padding=1),
        )

    def encode(self, occupancy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, logvar = self.encoder(occupancy).chunk(2, dim=1)
        return mean, logvar.clamp(-10, 10)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return self.decoder(latent)

    def loss(self, occupancy: torch.Tensor, kl_weight: float = 1e-3) -> torch.Tensor:
        mean, logvar = self.encode(occupancy)
        z = mean + torch.randn_like(mean) * torch.exp(0.5 * logvar)
        logits = self.decode(z)
        pos = occupancy.mean().clamp(0.02, 0.98)
        recon = nn.functional.binary_cross_entropy_with_logits(logits, occupancy, pos_weight=(1 - pos) / pos)
        kl = -0.5 * torch.mean(1 + logvar - mean.pow(2) - logvar.exp())
        return recon + kl_weight * kl


# ------------------------------------------------------------------------------------ conditioning


class ConditionEncoder(nn.Module):
    """Per view: CNN image features + conv mask features + conv pointmap features, summed, as
    (S/8)² patch tokens with a learned view embedding; views concatenated along the sequence."""

    def __init__(self, cfg: RecGenConfig):
        super().__init__()
        d = cfg.width

        def stem(channels):
            return nn.Sequential(
                nn.Conv2d(channels, 32, 3, stride=2, padding=1), nn.SiLU(),
                nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.SiLU(),
                nn.Conv2d(64, d, 3, stride=2, padding=1),
            )

        self.dinov2: nn.Module | None = None
        if cfg.dinov2:
            backbone = load_dinov2(cfg.dinov2)
            # a plain attribute: the frozen backbone is not part of the checkpoint's state dict
            object.__setattr__(self, "dinov2", backbone)
            self.image = nn.Linear(backbone.config.hidden_size, d)
        else:
            self.image = stem(3)
        self.mask = stem(1)
        self.pointmap = stem(3)
        patches = (cfg.crop // 8) ** 2
        self.position = nn.Parameter(torch.randn(1, patches, d) * 0.02)
        self.view = nn.Parameter(torch.randn(cfg.max_views, 1, d) * 0.02)
        self.null = nn.Parameter(torch.zeros(1, 1, d))  # the dropped (unconditional) condition

    def forward(self, rgb, mask, pointmap, view_valid: torch.Tensor) -> torch.Tensor:
        """→ (B, V·P, D) tokens; tokens of absent views (view_valid False) become the null token."""
        B, V = rgb.shape[:2]
        feats = self.mask(mask.flatten(0, 1)) + self.pointmap(pointmap.flatten(0, 1))
        feats = feats + (self._dinov2_features(self.dinov2, rgb.flatten(0, 1), feats.shape[-1])
                         if self.dinov2 is not None else self.image(rgb.flatten(0, 1)))
        tokens = feats.flatten(2).transpose(1, 2).reshape(B, V, -1, feats.shape[1]) + self.position[:, None]
        tokens = tokens + self.view[:V][None]
        tokens = torch.where(view_valid[:, :, None, None], tokens, self.null[:, None])
        return tokens.flatten(1, 2)

    def _dinov2_features(self, dinov2: nn.Module, rgb: torch.Tensor, side: int) -> torch.Tensor:
        """(N, 3, S, S) in [0, 1] → (N, D, S/8, S/8): DINOv2 patch tokens of the crop resized to
        (S/8)·14 px, so that its 14 px patches fall on the same (S/8)² grid as the mask features."""
        mean = torch.tensor([0.485, 0.456, 0.406], device=rgb.device).view(1, 3, 1, 1)
        std = torch.tensor([0.229, 0.224, 0.225], device=rgb.device).view(1, 3, 1, 1)
        x = nn.functional.interpolate(rgb, size=(side * 14, side * 14), mode="bilinear", align_corners=False)
        with torch.no_grad():
            hidden = dinov2(pixel_values=(x - mean) / std).last_hidden_state[:, -side * side:]
        return self.image(hidden).transpose(1, 2).reshape(rgb.shape[0], -1, side, side)


_DINOV2: dict[str, nn.Module] = {}


def load_dinov2(path: str):
    """A frozen DINOv2 (transformers) from a local directory, loaded once; no download."""
    from real2sim.errors import Real2SimError

    if path in _DINOV2:
        return _DINOV2[path]
    if not Path(path).is_dir():
        raise Real2SimError(f"{path}: DINOv2 weights not found (a local transformers checkpoint directory)")
    try:
        from transformers import AutoModel
    except ImportError as exc:
        raise Real2SimError("the DINOv2 image encoder needs the transformers package") from exc
    model = AutoModel.from_pretrained(path, local_files_only=True)
    model.eval().requires_grad_(False)
    _DINOV2[path] = model
    return model


# ------------------------------------------------------------------------------------ transformer


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t[:, None].float() * 1000.0 * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class Block(nn.Module):
    """AdaLN-Zero DiT block: self-attention, cross-attention to the condition, MLP."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False)
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(d)
        self.cross = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm3 = nn.LayerNorm(d, elementwise_affine=False)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(approximate="tanh"), nn.Linear(4 * d, d))
        modulation = nn.Linear(d, 6 * d)
        self.modulation = nn.Sequential(nn.SiLU(), modulation)
        nn.init.zeros_(modulation.weight)  # AdaLN-Zero: every block starts as the identity
        nn.init.zeros_(modulation.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, temb: torch.Tensor) -> torch.Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = self.modulation(temb)[:, None].chunk(6, dim=-1)
        h = self.norm1(x) * (1 + scale1) + shift1
        x = x + gate1 * self.attn(h, h, h, need_weights=False)[0]
        x = x + self.cross(self.norm2(x), cond, cond, need_weights=False)[0]
        h = self.norm3(x) * (1 + scale2) + shift2
        return x + gate2 * self.mlp(h)


class FlowTransformer(nn.Module):
    """Predicts the rectified-flow velocity of the shape latent tokens and the per-view pose tokens."""

    def __init__(self, cfg: RecGenConfig):
        super().__init__()
        d, r = cfg.width, cfg.latent_side
        self.cfg = cfg
        self.latent_in = nn.Linear(cfg.latent_channels, d)
        self.pose_in = nn.Linear(POSE_DIM, d)
        self.latent_position = nn.Parameter(torch.randn(1, r**3, d) * 0.02)
        self.pose_view = nn.Parameter(torch.randn(1, cfg.max_views, d) * 0.02)
        self.time = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(Block(d, cfg.heads) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(d, elementwise_affine=False)
        self.latent_out = nn.Linear(d, cfg.latent_channels)
        self.pose_out = nn.Linear(d, POSE_DIM)
        self.condition = ConditionEncoder(cfg)

    def forward(self, latent: torch.Tensor, pose: torch.Tensor, t: torch.Tensor, cond_tokens: torch.Tensor):
        """latent (B, C, r, r, r), pose (B, V, 10), t (B,), cond (B, N, D) → velocities of the same shapes."""
        B, C, r = latent.shape[0], latent.shape[1], latent.shape[2]
        V = pose.shape[1]
        x_lat = self.latent_in(latent.flatten(2).transpose(1, 2)) + self.latent_position
        x_pose = self.pose_in(pose) + self.pose_view[:, :V]
        x = torch.cat([x_lat, x_pose], dim=1)
        temb = self.time(timestep_embedding(t, x.shape[-1]))
        for block in self.blocks:
            x = block(x, cond_tokens, temb)
        x = self.norm(x)
        v_lat = self.latent_out(x[:, : r**3]).transpose(1, 2).reshape(B, C, r, r, r)
        v_pose = self.pose_out(x[:, r**3:])
        return v_lat, v_pose


class AppearanceFlow(nn.Module):
    """Stage 2: rectified flow over per-voxel colour, conditioned on the structure and the pose.

    One token per p³ patch of the R³ grid (p = R / r, the paper packs 2³ neighbourhoods): its
    noisy colours (3·p³) and the structure's occupancy (p³) in. As in the paper, a convolutional
    head with a skip connection from the voxels restores per-voxel detail: velocity =
    conv(SiLU(unpack(tokens → F·p³) + conv(voxels))). The
    stage-1 pose of each view, through a linear layer, is appended to that view's image + mask +
    pointmap condition tokens (the paper's pose conditioning, which places a label on the right
    side of a symmetric can). Colours are in [-1, 1].
    """

    def __init__(self, cfg: RecGenConfig):
        super().__init__()
        d, r = cfg.width, cfg.latent_side
        self.cfg = cfg
        self.patch = cfg.resolution // r
        cells = self.patch**3
        self.voxels_in = nn.Linear(4 * cells, d)
        self.position = nn.Parameter(torch.randn(1, r**3, d) * 0.02)
        self.pose_in = nn.Linear(POSE_DIM, d)
        self.time = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(Block(d, cfg.heads) for _ in range(cfg.appearance_depth))
        self.norm = nn.LayerNorm(d, elementwise_affine=False)
        features = 16
        self.out = nn.Linear(d, features * cells)
        self.skip = nn.Conv3d(4, features, 3, padding=1)
        self.head = nn.Sequential(nn.SiLU(), nn.Conv3d(features, features, 3, padding=1), nn.SiLU(),
                                  nn.Conv3d(features, 3, 3, padding=1))
        self.condition = ConditionEncoder(cfg)

    def _pack(self, grid: torch.Tensor) -> torch.Tensor:
        """(B, C, R, R, R) → (B, r³, C·p³)."""
        B, C, R = grid.shape[:3]
        p, r = self.patch, R // self.patch
        x = grid.reshape(B, C, r, p, r, p, r, p).permute(0, 2, 4, 6, 1, 3, 5, 7)
        return x.reshape(B, r**3, C * p**3)

    def _unpack(self, tokens: torch.Tensor, C: int) -> torch.Tensor:
        """(B, r³, C·p³) → (B, C, R, R, R)."""
        B, p = tokens.shape[0], self.patch
        r = round(tokens.shape[1] ** (1 / 3))
        x = tokens.reshape(B, r, r, r, C, p, p, p).permute(0, 4, 1, 5, 2, 6, 3, 7)
        return x.reshape(B, C, r * p, r * p, r * p)

    def conditions(self, batch: dict, pose: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Image + mask + pointmap tokens of each view followed by its pose token, (B, V·(P+1), D),
        and the first view's pose embedding (B, D) (zero when dropped)."""
        B, V = pose.shape[:2]
        tokens = self.condition(batch["rgb"], batch["mask"], batch["pointmap"], valid).reshape(B, V, -1, self.cfg.width)
        embedded = self.pose_in(pose)
        pose_tokens = torch.where(valid[..., None], embedded, self.condition.null[0])
        first = torch.where(valid[:, :1], embedded[:, 0], torch.zeros(()))
        return torch.cat([tokens, pose_tokens[:, :, None]], dim=2).flatten(1, 2), first

    def forward(self, colour: torch.Tensor, occupancy: torch.Tensor, t: torch.Tensor, cond):
        """colour (B, 3, R, R, R) noisy, occupancy (B, 1, R, R, R) in [0, 1], t (B,), cond from
        `conditions` → velocity (B, 3, R, R, R)."""
        cond, pose = cond
        voxels = torch.cat([colour, occupancy], dim=1)
        x = self.voxels_in(self._pack(voxels)) + self.position
        # the pose also modulates every block (AdaLN, with the timestep): a small model finds it
        # there much sooner than among the cross-attended tokens
        temb = self.time(timestep_embedding(t, x.shape[-1])) + pose
        for block in self.blocks:
            x = block(x, cond, temb)
        features = self._unpack(self.out(self.norm(x)), self.skip.out_channels)
        return self.head(features + self.skip(voxels))


# ------------------------------------------------------------------------------------ sampling


def euler_cfg_sample(velocity, x: tuple[torch.Tensor, ...], cond: tuple[torch.Tensor, ...],
                     uncond: tuple[torch.Tensor, ...], steps: int, cfg_scale: float,
                     guided: bool = True) -> tuple[torch.Tensor, ...]:
    """Euler integration of a rectified flow from noise (t = 0) to data (t = 1), with classifier-free
    guidance v = v_u + w·(v_c − v_u) (w = `cfg_scale`), both branches in one batched call.

    x: the state tensors, each (N, ...), at t = 0. cond / uncond: the condition tensors, each
    (N, ...), of the conditional and the unconditional branch. `velocity(x, t, context)` → the
    velocity of each state, with t (M,) and context the condition tensors: cond and uncond stacked
    along the batch (M = 2N), or cond alone (M = N) when not `guided` (uncond is then unused).

    Returns:
        the state tensors at t = 1, each (N, ...).
    """
    n = x[0].shape[0]
    context = tuple(torch.cat([c, u]) for c, u in zip(cond, uncond)) if guided else tuple(cond)
    for i in range(steps):
        t = torch.full((context[0].shape[0],), i / steps, device=x[0].device)
        v = velocity(tuple(torch.cat([s, s]) for s in x) if guided else x, t, context)
        if guided:
            v = tuple(vi[n:] + cfg_scale * (vi[:n] - vi[n:]) for vi in v)
        x = tuple(s + vi / steps for s, vi in zip(x, v))
    return x


class RecGen(nn.Module):
    """RecGen: stage 1 (VAE + flow transformer over shape latent and poses) and stage 2 (pose-
    conditioned per-voxel appearance), with their rectified-flow losses and Euler samplers."""

    latent_scale: torch.Tensor  # buffers, registered in __init__
    appearance_steps: torch.Tensor

    def __init__(self, cfg: RecGenConfig):
        super().__init__()
        self.cfg = cfg
        self.vae = StructureVAE(cfg)
        self.flow = FlowTransformer(cfg)
        self.appearance = AppearanceFlow(cfg)
        self.register_buffer("latent_scale", torch.ones(()))  # latent std over the training set
        self.register_buffer("appearance_steps", torch.zeros((), dtype=torch.long))  # 0: stage 2 untrained

    def conditions(self, batch: dict, drop: torch.Tensor | None = None) -> torch.Tensor:
        valid = batch["view_valid"]
        if drop is not None:
            valid = valid & ~drop[:, None]
        return self.flow.condition(batch["rgb"], batch["mask"], batch["pointmap"], valid)

    def flow_loss(self, batch: dict, generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        """L = L_CFM(S) + w·L_CFM(T), with condition dropout (CFG) and second-view dropout."""
        if "latent" in batch:  # precomputed VAE means (training caches them once the VAE is trained)
            x1_lat = batch["latent"] / self.latent_scale
        else:
            with torch.no_grad():
                x1_lat = self.vae.encode(batch["occupancy"])[0] / self.latent_scale
        x1_pose = batch["pose"]  # (B, V, 10), z-scored
        B = x1_lat.shape[0]
        dev = x1_lat.device
        rand = lambda *shape: torch.rand(*shape, generator=generator, device=dev)  # noqa: E731
        drop_cond = rand(B) < self.cfg.cond_dropout
        batch = dict(batch)
        if batch["view_valid"].shape[1] > 1 and self.training:
            drop_second = rand(B) < self.cfg.second_view_dropout
            valid = batch["view_valid"].clone()
            valid[:, 1:] &= ~drop_second[:, None]
            batch["view_valid"] = valid
        cond = self.conditions(batch, drop_cond)
        t = rand(B)
        n_lat = torch.randn(x1_lat.shape, generator=generator, device=dev)
        n_pose = torch.randn(x1_pose.shape, generator=generator, device=dev)
        tl = t.view(B, 1, 1, 1, 1)
        tp = t.view(B, 1, 1)
        x_lat = tl * x1_lat + (1 - tl) * n_lat
        x_pose = tp * x1_pose + (1 - tp) * n_pose
        v_lat, v_pose = self.flow(x_lat, x_pose, t, cond)
        loss_s = torch.mean((v_lat - (x1_lat - n_lat)) ** 2)
        pose_err = ((v_pose - (x1_pose - n_pose)) ** 2).mean(-1)
        valid = batch["view_valid"].float()
        loss_t = (pose_err * valid).sum() / valid.sum().clamp_min(1)
        loss = loss_s + self.cfg.pose_loss_weight * loss_t
        return loss, {"loss_shape": float(loss_s.detach()), "loss_pose": float(loss_t.detach())}

    @torch.no_grad()
    def sample(self, batch: dict, steps: int = 50, cfg_scale: float = 3.0, seed: int = 0, num_samples: int = 1):
        """Euler integration of the flow from noise (t = 0) to data (t = 1), with classifier-free guidance.

        Samples of seed `seed + k` (k < num_samples) for every batch item, in one batched pass
        (conditional and unconditional branches together). Sample k of item b is row k·B + b.

        Returns:
            occupancy logits (K·B, 1, R, R, R) and z-scored poses (K·B, V, 10).
        """
        B, V = batch["rgb"].shape[:2]
        r, C = self.cfg.latent_side, self.cfg.latent_channels
        lat, pose = [], []
        for k in range(num_samples):
            g = torch.Generator().manual_seed(seed + k)  # on the CPU: the same samples on any device
            lat.append(torch.randn((B, C, r, r, r), generator=g))
            pose.append(torch.randn((B, V, POSE_DIM), generator=g))
        dev = batch["rgb"].device
        x_lat, x_pose = torch.cat(lat).to(dev), torch.cat(pose).to(dev)
        cond = self.conditions(batch).repeat(num_samples, 1, 1)
        uncond = self.conditions(batch, torch.ones(B, dtype=torch.bool, device=dev)).repeat(num_samples, 1, 1)
        x_lat, x_pose = euler_cfg_sample(lambda xs, t, c: self.flow(xs[0], xs[1], t, c[0]), (x_lat, x_pose),
                                         (cond,), (uncond,), steps, cfg_scale, guided=cfg_scale != 1.0)
        return self.vae.decode(x_lat * self.latent_scale), x_pose

    def appearance_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """L_CFM of the voxel colours on and near the surface (soft occupancy > 0: inside and up to a
        voxel outside, so colours interpolate cleanly at the extracted surface), conditioned on the
        GT structure and poses (as the paper trains stage 2), with condition dropout."""
        occupancy = batch["occupancy"]
        x1 = batch["colour"].float() / 127.5 - 1.0
        B, dev = x1.shape[0], x1.device
        rand = lambda *shape: torch.rand(*shape, generator=generator, device=dev)  # noqa: E731
        valid = batch["view_valid"].clone()
        if valid.shape[1] > 1:
            valid[:, 1:] &= ~(rand(B) < self.cfg.second_view_dropout)[:, None]
        valid &= ~(rand(B) < self.cfg.cond_dropout)[:, None]
        cond = self.appearance.conditions(batch, batch["pose"], valid)
        t = rand(B)
        noise = torch.randn(x1.shape, generator=generator, device=dev)
        tt = t.view(B, 1, 1, 1, 1)
        v = self.appearance(tt * x1 + (1 - tt) * noise, occupancy, t, cond)
        weight = (occupancy > 0).float()
        return (((v - (x1 - noise)) ** 2).mean(1, keepdim=True) * weight).sum() / weight.sum().clamp_min(1)

    @torch.no_grad()
    def sample_appearance(self, batch: dict, occupancy: torch.Tensor, pose: torch.Tensor, steps: int = 25,
                          cfg_scale: float = 3.0, seed: int = 0) -> torch.Tensor:
        """Voxel colours (B, 3, R, R, R) in [0, 1] for a structure (B, 1, R, R, R) in [0, 1] and
        z-scored poses (B, V, 10), by Euler sampling with classifier-free guidance."""
        valid = batch["view_valid"]
        cond = self.appearance.conditions(batch, pose, valid)
        uncond = self.appearance.conditions(batch, pose, torch.zeros_like(valid))
        g = torch.Generator().manual_seed(seed)
        x = torch.randn(occupancy.shape[:1] + (3,) + occupancy.shape[2:], generator=g).to(occupancy.device)
        # context: (condition tokens, pose embedding, occupancy); both branches run even at cfg_scale 1
        (x,) = euler_cfg_sample(lambda xs, t, c: (self.appearance(xs[0], c[2], t, (c[0], c[1])),), (x,),
                                (*cond, occupancy), (*uncond, occupancy), steps, cfg_scale, guided=True)
        return ((x + 1) / 2).clamp(0, 1)
