"""Style families of the synthetic scenes: palettes, texture families, lighting and layout parameters.

Style ``A`` (warm homes: wood, fabric, beige paint, warm ceiling lights, closed rooms) is used for the
train/val/test splits; style ``B`` (cool modern flats: lacquer and metal, saturated fabrics, concrete and checker
floors, cold light, open-plan and L-shaped layouts, higher ceilings, other shape variants) is the
out-of-distribution split, as Replica is for the paper.  Colours are linear RGB in [0, 1].
"""
from dataclasses import dataclass, field
from typing import Dict, List, Tuple

import numpy as np

__all__ = ["Pattern", "Style", "STYLE_A", "STYLE_B", "style_for_split", "MaterialBank"]


class Pattern:
    """Texture families (ids stored per material)."""

    SOLID = 0
    STRIPES = 1  # stripes along local x (metres), period = scale
    CHECKER = 2  # 3D checker, cell = scale
    WOOD = 3  # wood grain, ring spacing ~ scale
    NOISE = 4  # fabric / blotchy value noise, cell = scale
    DRAWERS = 5  # front face: `scale` horizontal drawers with grooves and knobs
    DOORS = 6  # front face: two doors, a vertical split and handles
    SCREEN = 7  # front face: dark screen inside a thin frame
    PICTURE = 8  # front face: painted content (seeded by scale) inside a frame
    FIREPLACE = 9  # front face: brick with a dark, glowing opening
    FOLDS = 10  # curtain folds: shading varies along local y, period = scale
    TILES = 11  # square tiles with grout lines, tile = scale
    PLANKS = 12  # wood floor planks along x, plank width = scale


Palette = List[Tuple[float, float, float]]


@dataclass
class Style:
    name: str
    woods: Palette
    fabrics: Palette
    paints: Palette  # wall paints
    ceramics: Palette
    metals: Palette
    floor_patterns: List[int]
    floor_colors: Palette
    fabric_patterns: List[int]
    wood_patterns: List[int]
    light_color: Tuple[float, float, float]
    light_intensity: Tuple[float, float]
    light_falloff: float  # metres at which a light's irradiance halves
    ambient: Tuple[float, float]
    dim_room_prob: float  # chance a room is poorly lit
    footprint: Tuple[Tuple[float, float], Tuple[float, float]]  # (x range, y range) metres
    ceiling: Tuple[float, float]
    rooms: Tuple[int, int]
    open_plan_prob: float  # chance an interior wall is left out as a wide opening
    l_shape_prob: float
    column_prob: float
    variant_weights: Dict[str, List[float]] = field(default_factory=dict)

    def pick(self, rng: np.random.Generator, palette: Palette, jitter: float = 0.06) -> np.ndarray:
        c = np.asarray(palette[rng.integers(len(palette))], dtype=np.float64)
        return np.clip(c * (1.0 + rng.uniform(-jitter, jitter, 3)), 0.0, 1.0)

    def variant(self, rng: np.random.Generator, cls: str, n: int) -> int:
        w = np.asarray(self.variant_weights.get(cls, [1.0] * n), dtype=np.float64)[:n]
        return int(rng.choice(n, p=w / w.sum()))


STYLE_A = Style(
    name="A",
    woods=[(0.45, 0.28, 0.15), (0.60, 0.44, 0.28), (0.32, 0.20, 0.11), (0.72, 0.58, 0.40), (0.52, 0.36, 0.24)],
    fabrics=[(0.70, 0.63, 0.52), (0.45, 0.45, 0.47), (0.18, 0.22, 0.38), (0.38, 0.42, 0.25), (0.48, 0.16, 0.16),
             (0.80, 0.78, 0.72)],
    paints=[(0.85, 0.82, 0.75), (0.80, 0.74, 0.62), (0.70, 0.78, 0.68), (0.68, 0.74, 0.82), (0.88, 0.86, 0.84)],
    ceramics=[(0.92, 0.92, 0.90), (0.88, 0.87, 0.82)],
    metals=[(0.60, 0.60, 0.62), (0.70, 0.62, 0.40)],
    floor_patterns=[Pattern.PLANKS, Pattern.PLANKS, Pattern.TILES, Pattern.NOISE],
    floor_colors=[(0.55, 0.38, 0.22), (0.70, 0.55, 0.38), (0.78, 0.74, 0.66), (0.50, 0.48, 0.45)],
    fabric_patterns=[Pattern.NOISE, Pattern.NOISE, Pattern.STRIPES, Pattern.SOLID],
    wood_patterns=[Pattern.WOOD, Pattern.WOOD, Pattern.SOLID],
    light_color=(1.0, 0.90, 0.74),
    light_intensity=(0.9, 1.3),
    light_falloff=3.0,
    ambient=(0.25, 0.35),
    dim_room_prob=0.25,
    footprint=((6.0, 10.0), (5.0, 8.5)),
    ceiling=(2.4, 2.7),
    rooms=(3, 5),
    open_plan_prob=0.0,
    l_shape_prob=0.0,
    column_prob=0.0,
    variant_weights={"table": [0.7, 0.15, 0.15], "tv_monitor": [0.6, 0.4], "sink": [0.6, 0.4],
                     "chair": [0.5, 0.3, 0.2], "sofa": [0.7, 0.3], "cabinet": [0.7, 0.3]},
)

STYLE_B = Style(
    name="B",
    woods=[(0.90, 0.90, 0.88), (0.08, 0.08, 0.09), (0.40, 0.42, 0.45), (0.10, 0.35, 0.38), (0.75, 0.20, 0.12)],
    fabrics=[(0.85, 0.40, 0.08), (0.05, 0.50, 0.50), (0.40, 0.15, 0.50), (0.85, 0.75, 0.10), (0.75, 0.10, 0.15),
             (0.15, 0.15, 0.15)],
    paints=[(0.30, 0.31, 0.33), (0.58, 0.60, 0.62), (0.20, 0.32, 0.45), (0.75, 0.55, 0.50), (0.95, 0.95, 0.95)],
    ceramics=[(0.80, 0.84, 0.88), (0.20, 0.20, 0.22)],
    metals=[(0.85, 0.86, 0.88), (0.25, 0.25, 0.27)],
    floor_patterns=[Pattern.CHECKER, Pattern.NOISE, Pattern.TILES],
    floor_colors=[(0.35, 0.35, 0.36), (0.85, 0.85, 0.83), (0.20, 0.22, 0.25)],
    fabric_patterns=[Pattern.CHECKER, Pattern.STRIPES, Pattern.SOLID],
    wood_patterns=[Pattern.SOLID, Pattern.SOLID, Pattern.CHECKER],
    light_color=(0.80, 0.90, 1.0),
    light_intensity=(0.8, 1.6),
    light_falloff=2.0,
    ambient=(0.12, 0.30),
    dim_room_prob=0.35,
    footprint=((7.0, 12.0), (6.0, 10.0)),
    ceiling=(2.8, 3.2),
    rooms=(2, 4),
    open_plan_prob=0.5,
    l_shape_prob=0.5,
    column_prob=0.5,
    variant_weights={"table": [0.2, 0.6, 0.2], "tv_monitor": [0.3, 0.7], "sink": [0.3, 0.7],
                     "chair": [0.2, 0.3, 0.5], "sofa": [0.3, 0.7], "cabinet": [0.3, 0.7]},
)


def style_for_split(split: str) -> Style:
    return STYLE_B if split == "ood" else STYLE_A


class MaterialBank:
    """Growing table of materials; the renderer reads its arrays."""

    def __init__(self):
        self.base: List[np.ndarray] = []
        self.second: List[np.ndarray] = []
        self.pattern: List[int] = []
        self.scale: List[float] = []
        self.emit: List[float] = []

    def add(self, base, second=None, pattern: int = Pattern.SOLID, scale: float = 1.0, emit: float = 0.0) -> int:
        base = np.asarray(base, dtype=np.float64)
        second = base * 0.6 if second is None else np.asarray(second, dtype=np.float64)
        self.base.append(base)
        self.second.append(second)
        self.pattern.append(int(pattern))
        self.scale.append(float(scale))
        self.emit.append(float(emit))
        return len(self.pattern) - 1

    def arrays(self) -> Dict[str, np.ndarray]:
        return {
            "base": np.asarray(self.base, dtype=np.float32).reshape(-1, 3),
            "second": np.asarray(self.second, dtype=np.float32).reshape(-1, 3),
            "pattern": np.asarray(self.pattern, dtype=np.int64),
            "scale": np.asarray(self.scale, dtype=np.float32),
            "emit": np.asarray(self.emit, dtype=np.float32),
        }
