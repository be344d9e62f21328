"""RecGen stage 1 (DESIGN §6): a sparse-structure VAE and a flow transformer that denoises the
shape latent and one pose token per view jointly, conditioned on image + mask + pointmap features.

Shapes (B batch, V views, R occupancy resolution, r = R/4, C latent channels, S crop size):
- occupancy (B, 1, R, R, R) ↔ latent (B, C, r, r, r)
- condition: rgb (B, V, 3, S, S) in [0, 1], mask (B, V, 1, S, S), pointmap (B, V, 3, S, S) normalised
- pose tokens (B, V, 10), z-scored (see pose.py)
"""

from __future__ import annotations

import dataclasses
import math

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

    @property
    def latent_side(self) -> int:
        return self.resolution // 4


CONFIGS = {
    "cpu-small": RecGenConfig(),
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
        feats = (self.image(rgb.flatten(0, 1)) + self.mask(mask.flatten(0, 1)) + self.pointmap(pointmap.flatten(0, 1)))
        tokens = feats.flatten(2).transpose(1, 2).reshape(B, V, -1, feats.shape[1]) + self.position[:, None]
        tokens = tokens + self.view[:V][None]
        tokens = torch.where(view_valid[:, :, None, None], tokens, self.null[:, None])
        return tokens.flatten(1, 2)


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
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 6 * d))
        nn.init.zeros_(self.modulation[1].weight)  # AdaLN-Zero: every block starts as the identity
        nn.init.zeros_(self.modulation[1].bias)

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


class RecGen(nn.Module):
    """Stage 1 of RecGen: VAE + flow transformer, with the rectified-flow loss and Euler sampler."""

    def __init__(self, cfg: RecGenConfig):
        super().__init__()
        self.cfg = cfg
        self.vae = StructureVAE(cfg)
        self.flow = FlowTransformer(cfg)
        self.register_buffer("latent_scale", torch.ones(()))  # latent std over the training set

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
            g = torch.Generator().manual_seed(seed + k)
            lat.append(torch.randn((B, C, r, r, r), generator=g))
            pose.append(torch.randn((B, V, POSE_DIM), generator=g))
        x_lat, x_pose = torch.cat(lat), torch.cat(pose)
        n = x_lat.shape[0]
        cond = self.conditions(batch).repeat(num_samples, 1, 1)
        uncond = self.conditions(batch, torch.ones(B, dtype=torch.bool)).repeat(num_samples, 1, 1)
        guided = cfg_scale != 1.0
        both = torch.cat([cond, uncond]) if guided else cond
        for i in range(steps):
            t = torch.full((both.shape[0],), i / steps)
            xl = torch.cat([x_lat, x_lat]) if guided else x_lat
            xp = torch.cat([x_pose, x_pose]) if guided else x_pose
            v_lat, v_pose = self.flow(xl, xp, t, both)
            if guided:
                v_lat = v_lat[n:] + cfg_scale * (v_lat[:n] - v_lat[n:])
                v_pose = v_pose[n:] + cfg_scale * (v_pose[:n] - v_pose[n:])
            x_lat = x_lat + v_lat / steps
            x_pose = x_pose + v_pose / steps
        return self.vae.decode(x_lat * self.latent_scale), x_pose
