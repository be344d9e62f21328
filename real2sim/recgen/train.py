"""`real2sim train`: RecGen on `real2sim synth` data — the structure VAE, then the stage-1 flow
transformer, then the stage-2 appearance flow (each phase resumes where the last run stopped).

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
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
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
    missing, unexpected = model.load_state_dict({k: v for k, v in tensors.items() if not k.startswith("pose_")},
                                                strict=False)
    # a checkpoint from before stage 2 existed has no appearance weights: stage 2 stays off
    missing = [k for k in missing if not k.startswith("appearance")]
    if missing or unexpected:
        raise Real2SimError(f"{path}: checkpoint does not match its config.json "
                            f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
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
    for phase in ("vae", "flow", "appearance"):
        rows = [r for r in losses if r["phase"] == phase]
        if rows:
            ax.plot([r["step"] for r in rows], [r["loss"] for r in rows], label=phase)
    ax.set(xlabel="step", ylabel="loss", yscale="log", title="RecGen training")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _prepare(data: list[Path], cfg, seed: int, log) -> dict[str, torch.Tensor]:
    """The training tensors of every dataset, concatenated."""
    from real2sim.recgen.data import build_dataset

    parts = []
    for root in data:
        parts.append(build_dataset(Path(root), cfg, seed=seed, progress=lambda i, n, root=root: log(
            f"preparing {root}: scene {i}/{n}") if i % 50 == 0 or i == n else None))
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}


def train(*args, **kwargs) -> dict:
    """Train (or resume) a RecGen run (see `_train`); returns the final summary."""
    # Denormals flushed to zero: tiny activations late in training are otherwise ~100x slower on
    # the CPU. The flag is process-wide (numpy and scipy too), so it is restored afterwards.
    torch.set_flush_denormal(True)
    try:
        return _train(*args, **kwargs)
    finally:
        torch.set_flush_denormal(False)


def _train(config_name: str, data, out: Path, vae_steps: int = 1500, flow_steps: int = 4000, batch: int = 32,
           lr: float = 3e-4, seed: int = 0, appearance_steps: int = 0, dinov2: Path | None = None,
           device: str | None = None, log=print) -> dict:
    """Phases: `vae_steps` structure VAE, `flow_steps` stage-1 flow, `appearance_steps` stage-2 flow.
    `data`: one dataset directory or several (their samples are pooled). `dinov2`: a local
    DINOv2 checkpoint to use as the frozen image encoder instead of the CNN. `device`: default
    cuda when available, else cpu (the dataset stays in host memory; batches move).
    """
    cfg = CONFIGS[config_name]
    if dinov2 is not None:
        cfg = dataclasses.replace(cfg, dinov2=str(Path(dinov2).resolve()))
    data = [Path(d) for d in ([data] if isinstance(data, (str, Path)) else data)]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    t0 = time.perf_counter()
    tensors, normaliser = _load_tensors(out, data, cfg, seed, log)
    n_samples = int(tensors["occupancy"].shape[0])
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    model = RecGen(cfg)
    optimisers = _optimisers(model, lr)
    step, losses = _resume(out, model, optimisers, log)
    model.to(dev)
    _optimiser_state_to(optimisers, dev)
    generator = torch.Generator().manual_seed(seed + step)  # batch order, on the CPU
    noise = torch.Generator(device=dev).manual_seed(seed + step)  # the losses' draws
    batches = _batches(tensors, min(batch, n_samples), generator)
    phases = [("vae", vae_steps), ("flow", vae_steps + flow_steps),
              ("appearance", vae_steps + flow_steps + appearance_steps)]
    total = phases[-1][1]
    training = {"config": config_name, "data": [str(d) for d in data], "vae_steps": vae_steps,
                "flow_steps": flow_steps, "appearance_steps": appearance_steps, "batch": batch, "lr": lr, "seed": seed}
    model.train()
    while step < total:
        phase = next(name for name, end in phases if step < end)
        b = {k: v.to(dev) for k, v in next(batches).items()}
        if phase == "flow" and "latent" not in tensors:  # the VAE is frozen from here: encode the data once
            _cache_latents(model, tensors, dev, rescale=step == vae_steps)
            batches = _batches(tensors, min(batch, n_samples), generator)
            b = {k: v.to(dev) for k, v in next(batches).items()}
        loss = _optimise(model, optimisers[phase], phase, b, noise)
        step += 1
        if step % 25 == 0 or step == total:
            losses.append({"step": step, "phase": phase, "loss": float(loss.detach())})
        if step % 250 == 0 or step == total:
            log(f"step {step}/{total} {phase} loss {float(loss.detach()):.4f} ({time.perf_counter() - t0:.0f} s)")
            _write_run(out, model, optimisers, normaliser, step, losses,
                       {**training, "steps_done": step, "samples": n_samples,
                        "seconds": round(time.perf_counter() - t0, 1)})
    return {"steps": step, "seconds": time.perf_counter() - t0, "samples": n_samples,
            "final_loss": losses[-1]["loss"] if losses else None}


def _load_tensors(out: Path, data: list[Path], cfg, seed: int, log) -> tuple[dict[str, torch.Tensor], PoseNormaliser]:
    """The run's training tensors (prepared once into OUT/dataset.pt, then reused) with "pose_raw"
    replaced by z-scored "pose" (N, 2, 10) (0 for absent views), and the pose normaliser fitted on them."""
    dataset_path = out / "dataset.pt"
    if dataset_path.is_file():
        tensors = torch.load(dataset_path)
    else:
        tensors = _prepare(data, cfg, seed, log)
        torch.save(tensors, dataset_path)
    valid = tensors["view_valid"]
    normaliser = PoseNormaliser.fit(tensors["pose_raw"][valid])
    tensors["pose"] = torch.where(valid[..., None], normaliser.normalise(tensors["pose_raw"]), torch.zeros(()))
    del tensors["pose_raw"]
    return tensors, normaliser


def _optimisers(model: RecGen, lr: float) -> dict[str, torch.optim.Optimizer]:
    """One AdamW per phase, over the parameters that phase trains."""
    return {
        "vae": torch.optim.AdamW(model.vae.parameters(), lr=1e-3),
        "flow": torch.optim.AdamW(model.flow.parameters(), lr=lr, weight_decay=0.0),
        "appearance": torch.optim.AdamW(model.appearance.parameters(), lr=lr, weight_decay=0.0),
    }


def _resume(out: Path, model: RecGen, optimisers: dict, log) -> tuple[int, list[dict]]:
    """(steps done, loss rows) of the run in `out`, its weights and optimiser states loaded from
    OUT/state.pt (on the CPU); (0, []) for a new run."""
    state_path = out / "state.pt"
    if not state_path.is_file():
        return 0, []
    state = torch.load(state_path, map_location="cpu")
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:
        from real2sim.errors import Real2SimError

        raise Real2SimError(f"{state_path}: this run was trained with another --config or --dinov2; "
                            "resume it with the same ones (or use a new --out)") from exc
    for name, opt in optimisers.items():
        if f"{name}_opt" in state:
            opt.load_state_dict(state[f"{name}_opt"])
    log(f"resuming {out} at step {state['step']}")
    return state["step"], state["losses"]


def _optimiser_state_to(optimisers: dict, device: torch.device) -> None:
    """Move optimiser state loaded on the CPU to `device`, where its parameters are (step counts stay)."""
    for opt in optimisers.values():
        for st in opt.state.values():
            for k, v in st.items():
                if torch.is_tensor(v) and k != "step":
                    st[k] = v.to(device)


def _cache_latents(model: RecGen, tensors: dict, device: torch.device, rescale: bool) -> None:
    """Freeze the VAE and add its latent means of every sample, "latent" (N, C, r, r, r) on the CPU, to
    `tensors`. `rescale`: set the model's latent scale to their std (a resumed run keeps its own)."""
    model.vae.eval()
    n_samples = int(tensors["occupancy"].shape[0])
    with torch.no_grad():
        means = torch.cat([model.vae.encode(tensors["occupancy"][i:i + 64].to(device))[0].cpu()
                           for i in range(0, n_samples, 64)])
    if rescale:
        model.latent_scale.fill_(float(means.std().clamp_min(1e-3)))
    tensors["latent"] = means


def _optimise(model: RecGen, opt: torch.optim.Optimizer, phase: str, b: dict, noise: torch.Generator) -> torch.Tensor:
    """One optimiser step of `phase` on batch `b` (gradients clipped to norm 1 but for the VAE);
    returns the loss."""
    if phase == "vae":
        loss = model.vae.loss(b["occupancy"])
    elif phase == "flow":
        loss, _ = model.flow_loss(b, noise)
    else:
        loss = model.appearance_loss(b, noise)
    opt.zero_grad()
    loss.backward()
    if phase != "vae":
        torch.nn.utils.clip_grad_norm_(opt.param_groups[0]["params"], 1.0)
    opt.step()
    if phase == "appearance":
        model.appearance_steps += 1
    return loss


def _write_run(out: Path, model: RecGen, optimisers: dict, normaliser: PoseNormaliser, step: int, losses: list[dict],
               training: dict) -> None:
    """OUT/state.pt (weights, optimiser states, step, losses), checkpoint.safetensors + config.json
    (with `training`), losses.csv and losses.png."""
    torch.save({"model": model.state_dict(), **{f"{k}_opt": o.state_dict() for k, o in optimisers.items()},
                "step": step, "losses": losses}, out / "state.pt")
    save_checkpoint(out / "checkpoint.safetensors", model, normaliser, {"training": training})
    with open(out / "losses.csv", "w") as f:
        f.write("step,phase,loss\n" + "".join(f"{r['step']},{r['phase']},{r['loss']:.6g}\n" for r in losses))
    _plot(losses, out / "losses.png")
