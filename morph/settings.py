"""Fit settings: the ``[fit]`` table of a settings or scene file, one documented field each."""

from __future__ import annotations

from dataclasses import dataclass, field

from .errors import MorphInputError

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SliceReference:
    """``[[fit.reference]]``: the reference point of one row slice instead of the mean of its points."""

    row: int = field(metadata={"doc": "row slice (0 = next to the north pole)", "range": (0, None)})
    point: Vec3 = field(metadata={"doc": "reference point, world coordinates"})


@dataclass(frozen=True)
class Arc:
    """``[[fit.arc]]``: one arc of a row slice with its own reference point (paper Fig. 5)."""

    row: int = field(metadata={"doc": "row slice", "range": (0, None)})
    cols: tuple[int, int] = field(metadata={"doc": "first and last column of the arc (may wrap)", "range": (0, None)})
    point: Vec3 = field(metadata={"doc": "reference point of the arc, world coordinates"})


@dataclass(frozen=True)
class Destination:
    """``[[fit.destination]]``: an explicit destination for a lattice point (paper Fig. 7)."""

    index: list[int] = field(metadata={"doc": "[row, col] of the lattice point"})
    point: Vec3 = field(metadata={"doc": "destination, world coordinates (snapped to the source if on_surface)"})
    on_surface: bool = field(default=True, metadata={"doc": "snap to the closest source point and take its attributes"})


@dataclass(frozen=True)
class Pin:
    """``[[fit.pin]]``: make the lattice pass through a feature point (paper Fig. 6)."""

    index: list[int] = field(metadata={"doc": "[row, col] of the lattice point"})
    point: Vec3 = field(metadata={"doc": "feature point, world coordinates"})
    on_surface: bool = field(default=True, metadata={"doc": "snap the point to the closest source point first"})
    radius: int = field(default=3, metadata={"doc": "neighbour rings that blend into the pin", "range": (0, 64)})


@dataclass(frozen=True)
class FitSettings:
    """How one model is fitted. Every field may be given in ``[fit]``; command-line flags override."""

    rows: int = field(default=64, metadata={"doc": "latitude rings (row slices)", "range": (2, 4096)})
    cols: int = field(default=128, metadata={"doc": "points per ring (longitudes)", "range": (3, 8192)})
    up: str = field(default="y", metadata={"doc": "world axis of the lattice's north pole",
                                           "choices": ("x", "y", "z", "-x", "-y", "-z")})
    rotation: Vec3 | None = field(default=None, metadata={
        "doc": "lattice frame as XYZ Euler angles in degrees (replaces `up`)"})
    center: Vec3 | None = field(default=None, metadata={"doc": "ellipsoid centre (default: bounding-box centre)"})
    radii: Vec3 | None = field(default=None, metadata={
        "doc": "ellipsoid radii along local x, pole, z (default: smallest circumscribing, plus margin)"})
    margin: float = field(default=0.02, metadata={"doc": "relative margin of the automatic ellipsoid", "range": (0.0, 10.0)})
    normals: str = field(default="source", metadata={
        "doc": "'source': interpolated source normal at the hit; 'lattice': computed from the fitted lattice",
        "choices": ("source", "lattice")})
    vertex_average: str = field(default="barycentric", metadata={
        "doc": "vertex data at a hit: 'barycentric' interpolation or the paper's 'plain' average",
        "choices": ("barycentric", "plain")})
    auto_arcs: bool = field(default=True, metadata={"doc": "split slices with misses into arcs automatically"})
    max_arcs: int = field(default=4, metadata={"doc": "most arcs per slice for automatic division", "range": (2, 64)})
    refine: bool = field(default=True, metadata={
        "doc": "run the refinement stage after the paper's ray shrink (false: the paper's stage alone)"})
    refine_method: str = field(default="auto", metadata={
        "doc": "'auto': a spherical map for one closed genus-0 body, else the envelope; 'spherical' "
               "(an error for other sources) or 'envelope'",
        "choices": ("auto", "spherical", "envelope")})
    rings: str = field(default="slices", metadata={
        "doc": "the refined lattice's rings: 'slices': near the heights of the paper's slices (the same rows "
               "on corresponding heights of different models, for morphing); 'surface': spaced evenly along "
               "the model's surface where that covers as well (a closer fit of each model on its own)",
        "choices": ("slices", "surface")})
    refine_iterations: int = field(default=12, metadata={
        "doc": "solves of the envelope refinement (at most 12: the stiffness schedule)", "range": (0, 12)})
    reference: list[SliceReference] = field(default_factory=tuple, metadata={"doc": "per-slice reference points"})
    arc: list[Arc] = field(default_factory=tuple, metadata={"doc": "manual arc division"})
    destination: list[Destination] = field(default_factory=tuple, metadata={"doc": "explicit destinations"})
    pin: list[Pin] = field(default_factory=tuple, metadata={"doc": "pins to feature points"})

    def validate(self, where: str) -> None:
        """Checks that need the lattice size (indices and rows within it)."""
        for i, r in enumerate(self.reference):
            if r.row >= self.rows:
                raise MorphInputError(f"{where}.reference[{i}].row: {r.row} is outside 0..{self.rows - 1}")
        for i, a in enumerate(self.arc):
            if a.row >= self.rows:
                raise MorphInputError(f"{where}.arc[{i}].row: {a.row} is outside 0..{self.rows - 1}")
            if max(a.cols) >= self.cols:
                raise MorphInputError(f"{where}.arc[{i}].cols: {list(a.cols)} is outside 0..{self.cols - 1}")
        for name, items in (("destination", self.destination), ("pin", self.pin)):
            for i, p in enumerate(items):
                if len(p.index) != 2 or not (0 <= p.index[0] < self.rows and 0 <= p.index[1] < self.cols):
                    raise MorphInputError(f"{where}.{name}[{i}].index: {list(p.index)} is not a [row, col] "
                                          f"inside the {self.rows}x{self.cols} lattice")

    def replace(self, **changes) -> "FitSettings":
        import dataclasses

        new = dataclasses.replace(self, **changes)
        new.validate("fit")
        return new
