"""The fixed test layouts of O3FGrasp-v0 (the paper's Fig. 5 levels, coordinates from the
authors' code; they live in configs/env/O3FGrasp-v0.yaml under `layouts`)."""

from __future__ import annotations

import torch

LEVEL_INDEX = {"easy": 0, "medium": 1, "hard": 2}


def grasp_layout_positions(cfg: dict, index: int) -> torch.Tensor:
    """(1 + obstacles, 3) absolute cube centres of layout `index`: target first."""
    layout = cfg["layouts"][index]
    cx, cy = cfg["table_center"]
    rel = torch.tensor([layout["target"]] + layout["obstacles"], dtype=torch.float32)
    return rel + torch.tensor([cx, cy, 0.0])


def grasp_layout_tensors(cfg: dict, num_slots: int, device) -> list[tuple[torch.Tensor, torch.Tensor, int]]:
    """Per layout: positions (num_slots, 3), active mask (num_slots,), level index."""
    out = []
    for i, layout in enumerate(cfg["layouts"]):
        pos = grasp_layout_positions(cfg, i)
        padded = torch.zeros((num_slots, 3))
        padded[: len(pos)] = pos
        active = torch.arange(num_slots) < len(pos)
        out.append((padded.to(device), active.to(device), LEVEL_INDEX[layout["level"]]))
    return out
