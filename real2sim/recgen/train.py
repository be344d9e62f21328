"""`real2sim train`: RecGen stage 1 on `real2sim synth` data — VAE first, then the flow transformer.

RUN/ holds dataset.pt (the prepared tensors, reused), checkpoint.safetensors (weights, pose
statistics, latent scale), config.json (model config, training arguments, steps done), state.pt
(optimiser state: `train` resumes from it), losses.csv and losses.png.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import torch

from real2sim.recgen.model import CONFIGS, RecGen, RecGenConfig
from real2sim.recgen.pose import PoseNormaliser


def save_checkpoint(path: Path, model: RecGen, normaliser: PoseNormaliser, extra: dict | None = None) -> None:
    """checkpoint.safetensors + config.json beside it."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    tensors.update(normaliser.state())
    save_file(tensors, str(path))
    config = {"model": dataclasses.asdict(model.cfg), **(extra or {})}
    path.with_name("config.json").write_text(json.dumps(config, indent=2))


def load_checkpoint(path: Path) -> tuple[RecGen, PoseNormaliser]:
    """A model (eval mode) and its pose normaliser from checkpoint.safetensors + config.json."""
    from safetensors.torch import load_file

    from real2sim.errors import Real2SimError

    path = Path(path)
    config_path = path.with_name("config.json")
    if not path.is_file() or not config_path.is_file():
        raise Real2SimError(f"{path}: RecGen checkpoint not found (needs checkpoint.safetensors + config.json)")
    cfg = RecGenConfig(**json.loads(config_path.read_text())["model"])
    tensors = load_file(str(path))
    normaliser = PoseNormaliser.from_state(tensors)
    model = RecGen(cfg)
    model.load_state_dict({k: v for k, v in tensors.items() if not k.startswith("pose_")})
    model.eval()
    return model, normaliser


def _batches(data: dict, batch: int, generator: torch.Generator):
    n = data["occupancy"].shape[0]
    while True:
        order = torch.randperm(n, generator=generator)
        for i in range(0, n - batch + 1 if n >= batch else 1, batch):
            idx = order[i:i + batch]
            yield {k: v[idx] for k, v in data.items()}


def _plot(losses: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for phase in ("vae", "flow"):
        rows = [r for r in losses if r["phase"] == phase]
        if rows:
            ax.plot([r["step"] for r in rows], [r["loss"] for r in rows], label=phase)
    ax.set(xlabel="step", ylabel="loss", yscale="log", title="RecGen training")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train(config_name: str, data: Path, out: Path, vae_steps: int = 1500, flow_steps: int = 4000, batch: int = 32,
          lr: float = 3e-4, seed: int = 0, log=print) -> dict:
    """Train (or resume) a RecGen run; returns the final summary."""
    from real2sim.recgen.data import build_dataset

    cfg = CONFIGS[config_name]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    torch.set_flush_denormal(True)  # tiny activations late in training are otherwise ~100x slower on CPU
    t0 = time.perf_counter()
    dataset_path = out / "dataset.pt"
    if dataset_path.is_file():
        tensors = torch.load(dataset_path)
    else:
        tensors = build_dataset(Path(data), cfg, seed=seed,
                                progress=lambda i, n: log(f"preparing data: scene {i}/{n}") if i % 20 == 0 or i == n else None)
        torch.save(tensors, dataset_path)
    valid = tensors["view_valid"]
    normaliser = PoseNormaliser.fit(tensors["pose_raw"][valid])
    tensors["pose"] = torch.where(valid[..., None], normaliser.normalise(tensors["pose_raw"]), torch.zeros(()))
    del tensors["pose_raw"]
    model = RecGen(cfg)
    vae_opt = torch.optim.AdamW(model.vae.parameters(), lr=1e-3)
    flow_opt = torch.optim.AdamW(model.flow.parameters(), lr=lr, weight_decay=0.0)
    state_path = out / "state.pt"
    step, losses = 0, []
    if state_path.is_file():
        state = torch.load(state_path)
        model.load_state_dict(state["model"])
        vae_opt.load_state_dict(state["vae_opt"])
        flow_opt.load_state_dict(state["flow_opt"])
        step, losses = state["step"], state["losses"]
        log(f"resuming {out} at step {step}")
    generator = torch.Generator().manual_seed(seed + step)
    batches = _batches(tensors, min(batch, tensors["occupancy"].shape[0]), generator)
    total = vae_steps + flow_steps

    def checkpoint():
        torch.save({"model": model.state_dict(), "vae_opt": vae_opt.state_dict(), "flow_opt": flow_opt.state_dict(),
                    "step": step, "losses": losses}, state_path)
        save_checkpoint(out / "checkpoint.safetensors", model, normaliser,
                        {"training": {"config": config_name, "data": str(data), "vae_steps": vae_steps,
                                      "flow_steps": flow_steps, "batch": batch, "lr": lr, "seed": seed,
                                      "steps_done": step, "samples": int(tensors["occupancy"].shape[0])}})
        with open(out / "losses.csv", "w") as f:
            f.write("step,phase,loss\n" + "".join(f"{r['step']},{r['phase']},{r['loss']:.6g}\n" for r in losses))
        _plot(losses, out / "losses.png")

    model.train()
    while step < total:
        b = next(batches)
        if step < vae_steps:
            loss = model.vae.loss(b["occupancy"])
            vae_opt.zero_grad()
            loss.backward()
            vae_opt.step()
            phase = "vae"
        else:
            if "latent" not in tensors:  # the VAE is frozen from here: encode the data once
                model.vae.eval()
                with torch.no_grad():
                    means = torch.cat([model.vae.encode(tensors["occupancy"][i:i + 64])[0]
                                       for i in range(0, tensors["occupancy"].shape[0], 64)])
                model.latent_scale.fill_(float(means.std().clamp_min(1e-3)))
                tensors["latent"] = means
                batches = _batches(tensors, min(batch, tensors["occupancy"].shape[0]), generator)
                b = next(batches)
            loss, _ = model.flow_loss(b, generator)
            flow_opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.flow.parameters(), 1.0)
            flow_opt.step()
            phase = "flow"
        step += 1
        if step % 25 == 0 or step == total:
            losses.append({"step": step, "phase": phase, "loss": float(loss.detach())})
        if step % 250 == 0 or step == total:
            log(f"step {step}/{total} {phase} loss {float(loss.detach()):.4f} ({time.perf_counter() - t0:.0f} s)")
            checkpoint()
    return {"steps": step, "seconds": time.perf_counter() - t0, "samples": int(tensors["occupancy"].shape[0]),
            "final_loss": losses[-1]["loss"] if losses else None}
