"""Training the screw classifier: deterministic, on the CPU, from the simulator's crops.

``train(config, data, held_out)`` reads as its steps: the seeded model, epochs of AdamW with flips and 90-degree turns as
augmentation, the held-out evaluation (accuracy, per-kind accuracy, confusion matrix), and the
weights with their card beside them. Same config, same machine: the same weights (torch's
deterministic algorithms, one seed for everything, a fixed number of threads). The data come from
the simulator (``components.sim.screw_dataset``, which holds the truth to label them); ``qam
train screws`` joins the two, so this module never touches the truth.
"""
from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np
import torch
from pydantic import BaseModel, Field
from torch import nn

from components.screws.model import CLASSES, WEIGHTS_DIR, XceptionMini


class TrainConfig(BaseModel):
    seed: int = Field(0, description="model init, batch order, augmentation")
    data_seed: int = Field(1, description="poses, lights and lens draws of the dataset")
    views_per_scene: int = Field(100, ge=1)
    hard_negatives: float = Field(4.0, ge=0, le=10, description="the training scenes' nail heads, specks and holes, "
                                  "times the default scene's")
    epochs: int = Field(14, ge=1)
    max_steps: int | None = Field(None, description="stop after this many steps (a smoke run)")
    batch: int = Field(128, ge=8)
    lr: float = Field(3e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    threads: int = Field(2, ge=1)
    out: Path = Field(WEIGHTS_DIR, description="where screw_cnn.pt and card.json go")


def augment(x: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """Random flips and quarter turns: a screw head has no up."""
    k = int(torch.randint(0, 4, (1,), generator=g))
    x = torch.rot90(x, k, dims=(2, 3))
    if bool(torch.randint(0, 2, (1,), generator=g)):
        x = torch.flip(x, dims=(3,))
    return x


def predict(model: nn.Module, x: np.ndarray, batch: int = 512) -> np.ndarray:
    """(n,) screw probability."""
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            out.append(torch.softmax(model(torch.from_numpy(x[i:i + batch])), dim=1)[:, 1].numpy())
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def evaluate(model: nn.Module, data: dict[str, np.ndarray], threshold: float = 0.5) -> dict:
    kinds = [str(k) for k in data.get("kind_names", [])]
    p = predict(model, data["x"])
    pred = (p >= threshold).astype(int)
    y = data["y"]
    confusion = [[int(((y == a) & (pred == b)).sum()) for b in range(len(CLASSES))] for a in range(len(CLASSES))]
    per_kind = {(kinds[k] if k < len(kinds) else str(k)): float((pred[data["kind"] == k] == y[data["kind"] == k]).mean())
                for k in np.unique(data["kind"])}
    hough = data["source"] == 0
    return {"samples": int(len(y)), "accuracy": float((pred == y).mean()),
            "recall_screw": float(pred[y == 1].mean()) if (y == 1).any() else None,
            "false_positive_rate": float(pred[y == 0].mean()) if (y == 0).any() else None,
            "hough_candidates_accuracy": float((pred[hough] == y[hough]).mean()) if hough.any() else None,
            "confusion": {"rows_true_cols_predicted": list(CLASSES), "matrix": confusion}, "per_kind_accuracy": per_kind}


def train(config: TrainConfig, data: dict[str, np.ndarray], held_out: dict[str, np.ndarray], log=print) -> dict:
    """``data`` / ``held_out``: crops and labels (``x``, ``y``, ``kind``, ``source``, ``kind_names``,
    ``seeds``) as the simulator's ``screw_dataset.load_or_build`` makes them."""
    torch.manual_seed(config.seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(config.threads)
    log(f"data: {len(data['y'])} training crops ({int(data['y'].sum())} screws), {len(held_out['y'])} held out")
    model = XceptionMini()
    x, y = torch.from_numpy(data["x"]), torch.from_numpy(data["y"])
    weight = torch.tensor([1.0, float((y == 0).sum()) / max(int((y == 1).sum()), 1)])  # balance the classes
    loss_fn = nn.CrossEntropyLoss(weight=weight)
    steps_per_epoch = (len(y) + config.batch - 1) // config.batch
    total = steps_per_epoch * config.epochs if config.max_steps is None else min(config.max_steps, steps_per_epoch * config.epochs)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=total)
    g = torch.Generator().manual_seed(config.seed)
    losses, step = [], 0
    for epoch in range(config.epochs):
        model.train()
        order = torch.randperm(len(y), generator=g)
        for i in range(0, len(y), config.batch):
            if step >= total:
                break
            idx = order[i:i + config.batch]
            loss = loss_fn(model(augment(x[idx], g)), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
            step += 1
        log(f"epoch {epoch + 1}/{config.epochs}: loss {np.mean(losses[-steps_per_epoch:]):.4f} (step {step}/{total})")
        if step >= total:
            break
    result = evaluate(model, held_out)
    log(f"held out: accuracy {result['accuracy']:.4f}, screw recall {result['recall_screw']}, "
        f"false positives {result['false_positive_rate']}")
    card = {"model": "XceptionMini", "classes": list(CLASSES), "parameters": sum(p.numel() for p in model.parameters()),
            "input": "3x32x32 crop of 24 mm square around a Hough candidate, divided by its median colour (crops.py)",
            "data": {"generator": "components.sim.screw_dataset", "train_scene_seeds": data["seeds"].tolist(),
                     "held_out_scene_seeds": held_out["seeds"].tolist(), "views_per_scene": config.views_per_scene,
                     "hard_negatives": config.hard_negatives, "data_seed": config.data_seed,
                     "train_crops": int(len(y)), "train_screws": int(y.sum())},
            "training": {**config.model_dump(mode="json", exclude={"out"}), "steps": step,
                         "loss_first": losses[0] if losses else None, "loss_last_epoch": float(np.mean(losses[-steps_per_epoch:])),
                         "torch": torch.__version__, "machine": platform.machine()},
            "held_out": result}
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), out / "screw_cnn.pt")
    (out / "card.json").write_text(json.dumps(card, indent=2) + "\n")
    return {"card": card, "losses": losses}
