"""The pipeline config: one YAML file, one section per stage, validated on load.

Every key is SI (m, s, N, kg, Pa, Hz where said), unless the config states its units
(``units: {length: mm}``, as SoftRobots scenes use): the keys with a dimension, declared
beside each field (``json_schema_extra={"unit": ...}``), are then converted to SI once,
before validation (:mod:`.units`). Unknown keys, wrong types, numbers that are not finite
and out-of-range values are refused with the key path, e.g.
``[material -> poisson_ratio] must be > -1 and < 0.5 (got 0.6)``. The YAML itself is read
without duplicate keys or runaway aliases (:mod:`.yaml_load`).

The schema is written with pydantic models (``extra="forbid"``); `docs/config.md` is the
key-by-key reference (``softtrack config-doc`` prints it from these models).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from . import defaults
from .errors import ConfigError
from .tune import space as tune_space
from .units import LENGTH_UNITS, MASS_UNITS, POINT_AND_DIRECTION, TIME_UNITS, convert_to_si, is_si
from .fem.elements import DEFAULT_ELEMENT
from .mesh.budget import DEFAULT_MAX_NODES
from .mesh.trunk import TrunkParams
from .runtime import DEFAULT_ANTI_WINDUP, DEFAULT_BACK_CALCULATION_GAIN

Vec3 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0)]


def _unit(dimension: str) -> dict[str, str]:
    """Field metadata: the key's dimension, converted from the config's ``units``."""
    return {"unit": dimension}


LENGTH = _unit("length")


class _Section(BaseModel):
    # allow_inf_nan=False: every float key must be finite (YAML's .inf, .nan and 1e400 are not
    # values of any physical quantity, and fail far from their key otherwise)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class _NullIsNotGiven(_Section):
    """A section where a key set to null is a key not given (its default applies)."""

    @model_validator(mode="before")
    @classmethod
    def _null_is_not_given(cls, data: Any) -> Any:
        if isinstance(data, dict):
            return {k: v for k, v in data.items() if v is not None}
        return data


# --------------------------------------------------------------------------------------
# mesh
# --------------------------------------------------------------------------------------


class TrunkGeometry(_Section):
    """The paper's trunk (method.md §1): a tapered cylinder along +z, base fixed at z = 0."""

    length: PositiveFloat = Field(TrunkParams.length, description="body length along z, m", json_schema_extra=LENGTH)
    base_diameter: PositiveFloat = Field(TrunkParams.base_diameter, description="diameter at the fixed base, m", json_schema_extra=LENGTH)
    tip_diameter: PositiveFloat = Field(TrunkParams.tip_diameter, description="diameter at the free tip, m", json_schema_extra=LENGTH)
    n_cables: int = Field(4, ge=1, le=16, description="cables, evenly spaced in angle")
    cable_radius_fraction: float = Field(
        TrunkParams.cable_radius_fraction, gt=0, lt=1, description="cable line radius as a fraction of the local radius"
    )
    cable_end_fraction: float = Field(
        TrunkParams.cable_length_fraction, gt=0, le=1, description="where the cables end, as a fraction of the length"
    )
    refinement: float = Field(
        1.0,
        gt=0,
        le=20,
        description="mesh resolution scale: radial and axial divisions times this factor; "
        "1 gives 1554 nodes (the paper's 1557), 4.4 about 100k",
    )
    n_radial: int = Field(TrunkParams.n_radial, ge=1, le=200, description="rings per cross-section (before refinement)")
    n_sectors: int = Field(TrunkParams.n_sectors, ge=3, le=64, description="nodes on the first ring; ring j has n_sectors·j")
    n_axial: int = Field(TrunkParams.n_axial, ge=1, le=5000, description="axial layers (before refinement)")
    axial_grading: Literal["taper", "uniform"] = Field(
        TrunkParams.axial_grading, description="layer spacing follows the local radius (taper) or is even"
    )


class BoxGeometry(_Section):
    """A clamped prismatic beam along +x, clamped at x = 0 (fast test body)."""

    length: PositiveFloat = Field(0.10, description="m, along x", json_schema_extra=LENGTH)
    width: PositiveFloat = Field(0.01, description="m, along y", json_schema_extra=LENGTH)
    height: PositiveFloat = Field(0.01, description="m, along z", json_schema_extra=LENGTH)
    divisions: tuple[int, int, int] = Field((20, 2, 2), description="hexahedra along x, y, z")
    n_cables: Literal[2, 4] = Field(4, description="cables along the beam")

    @field_validator("divisions")
    @classmethod
    def _positive_divisions(cls, v: tuple[int, int, int]) -> tuple[int, int, int]:
        if min(v) < 1:
            raise ValueError("every division count must be >= 1")
        return v


class ImportSource(_Section):
    """An existing tetrahedral mesh (.vtk legacy, .vtu, Gmsh .msh), read with meshio."""

    path: Path = Field(description="mesh file; relative paths are relative to the config file")
    scale: PositiveFloat = Field(
        1.0,
        description="factor from the file's length unit to the config's (0.001 for a mesh in mm in an SI config; 1 when the file is in the config's units)",
        json_schema_extra={**LENGTH, "default_in_config_units": True},
    )


class SurfaceSource(_Section):
    """A closed surface (.stl/.obj) tetrahedralised by the mesher."""

    path: Path = Field(description="surface file; relative to the config file")
    scale: PositiveFloat = Field(
        1.0, description="factor from the file's length unit to the config's",
        json_schema_extra={**LENGTH, "default_in_config_units": True},
    )
    element_size: PositiveFloat = Field(description="target tetrahedron edge length, m", json_schema_extra=LENGTH)


class FixedSelector(_Section):
    """One selector of fixed (Dirichlet) nodes; give exactly one of its fields.

    ``box`` is SOFA's ``BoxROI`` (an axis-aligned box, nodes inside or on it, plus
    ``tolerance`` of slack on every face); ``nodes`` SOFA's ``FixedConstraint`` indices
    (0-based, in the mesh file's own node numbering, as SOFA numbers the loader's points).
    """

    box: tuple[Vec3, Vec3] | None = Field(
        None, description="[[xmin,ymin,zmin],[xmax,ymax,zmax]], m: nodes inside or on the box (SOFA BoxROI)", json_schema_extra=LENGTH
    )
    plane: tuple[Vec3, Vec3] | None = Field(
        None, description="[point, normal]: nodes on the plane (point in m)", json_schema_extra=_unit(POINT_AND_DIRECTION)
    )
    points: list[Vec3] | None = Field(None, description="nodes nearest to these points, m", json_schema_extra=LENGTH)
    nodes: list[Annotated[int, Field(ge=0)]] | None = Field(
        None, description="node indices, 0-based, in the mesh file's numbering (SOFA FixedConstraint indices)"
    )
    tolerance: PositiveFloat = Field(1e-6, description="distance tolerance for box/plane/points, m", json_schema_extra=LENGTH)

    @model_validator(mode="after")
    def _exactly_one(self) -> "FixedSelector":
        given = [k for k in ("box", "plane", "points", "nodes") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of 'box', 'plane', 'points', 'nodes' "
                f"(got {given or 'none'})"
            )
        return self


class CableSpec(_Section):
    """A cable (SoftRobots ``CableConstraint``): the pulling point first, then the points
    attached to the body, m."""

    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", description="the cable's output row name")
    points: list[Vec3] = Field(
        min_length=2, description="m: the pulling point, then the cable's points along the body (SoftRobots: pullPoint, "
        "then the cable's positions at indices); points outside the body attach to their nearest element",
        json_schema_extra=LENGTH,
    )
    has_pull_point: bool = Field(
        True,
        description="SoftRobots hasPullPoint: points[0] is fixed in space, the motor (true); or it is the cable's "
        "first point and attached to the body like the others (false)",
    )


class MarkerSpec(_Section):
    """An output marker attached to the body, m."""

    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", description="rows <name>.x, <name>.y, <name>.z")
    point: Vec3 = Field(description="m (a SoftRobots effector position)", json_schema_extra=LENGTH)


class MeshSection(_Section):
    """Stage ``mesh``: where the body comes from, and its boundary conditions.

    ``trunk`` and ``box`` generate their own fixed nodes, cables and markers (``fixed``,
    ``cables`` and ``markers`` then add to or replace them: see each key). ``import`` and
    ``surface`` need all three.
    """

    source: Literal["trunk", "box", "import", "surface"] = Field(
        "trunk", description="parametric trunk, clamped beam, imported tetrahedral mesh, or closed surface"
    )
    trunk: TrunkGeometry = TrunkGeometry()
    box: BoxGeometry = BoxGeometry()
    import_: ImportSource | None = Field(None, alias="import")
    surface: SurfaceSource | None = None
    fixed: list[FixedSelector] | None = Field(
        None, description="fixed-node selectors (replace a generator's own)"
    )
    cables: list[CableSpec] | None = Field(None, description="cables (replace a generator's own)")
    markers: list[MarkerSpec] | None = Field(
        None, description="markers (replace a generator's own)"
    )
    reorient: bool = Field(True, description="re-orient inverted tetrahedra instead of refusing")
    attach_tolerance: float | None = Field(
        None,
        gt=0,
        description="m: largest distance outside the body of a cable point or marker, attached to its nearest element "
        "as SOFA's BarycentricMapping does; default one edge of that element (mesh/locate.py)",
        json_schema_extra=LENGTH,
    )

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @model_validator(mode="after")
    def _source_complete(self) -> "MeshSection":
        if self.source == "import" and self.import_ is None:
            raise ValueError("source 'import' needs an 'import' section with 'path'")
        if self.source == "surface" and self.surface is None:
            raise ValueError("source 'surface' needs a 'surface' section with 'path'")
        if self.source in ("import", "surface"):
            missing = [k for k in ("fixed", "cables", "markers") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"source '{self.source}' needs {', '.join(missing)}")
        if self.fixed is not None and len(self.fixed) == 0:
            raise ValueError("'fixed' is empty: at least one fixed-node selector is needed")
        if self.cables is not None and len(self.cables) == 0:
            raise ValueError("'cables' is empty: at least one cable is needed")
        return self


# --------------------------------------------------------------------------------------
# material and assemble
# --------------------------------------------------------------------------------------


#: The range of Young's moduli of solids, Pa: from the softest hydrogels (about 10 Pa) to
#: diamond (1.2 TPa). A value outside is a unit slip (450 for 450 kPa without ``units``) or
#: a typo, and it fails far from its key (a singular factorisation) otherwise.
YOUNG_MODULUS_RANGE_PA: tuple[float, float] = (10.0, 1.2e12)
#: The range of densities of solids, kg/m³: from aerogels (about 1) to osmium (22,590).
DENSITY_RANGE_KG_M3: tuple[float, float] = (1.0, 2.3e4)


def _in_physical_range(value: float, bounds: tuple[float, float], what: str, unit: str) -> float:
    lo, hi = bounds
    if not lo <= value <= hi:
        raise ValueError(f"{what} {value:g} {unit} is outside the range of solids, {lo:g} to {hi:g} {unit} "
                         "(are the units right? a config in mm states units: {length: mm})")
    return value


class MaterialUncertainty(_NullIsNotGiven):
    """Relative bounds of an uncertain material (method.md §4b; softtrack_cli/model/uncertainty.py).

    Each key given is a relative bound ``δ`` in (0, 1): the parameter may be anywhere in
    ``[(1 − δ) p, (1 + δ) p]`` about this section's value. Stage ``bound`` measures η at the
    box's ``2^k`` vertices (the η the certificate rests on is the largest), and ``certify``
    checks the full-order loop at each (the verdict covers the box). The key lives in
    ``material`` because the parameters it bounds do; it is not part of the model ``assemble``
    builds (changing it rebuilds nothing but the vertices). The vertices are samples of the
    box, not a proof over its interior.
    """

    young_modulus: float | None = Field(
        None, gt=0, lt=1, description="δ_E: Young's modulus within (1 ± δ_E) E, e.g. 0.2 (between casts)")
    damping_ratio: float | None = Field(
        None, gt=0, lt=1, description="δ_ζ: the damping within (1 ± δ_ζ) (ζ, or both Rayleigh coefficients "
        "when they are given), e.g. 0.5")
    density: float | None = Field(
        None, gt=0, lt=1, description="δ_ρ: the density (or total_mass) within (1 ± δ_ρ)")

    @model_validator(mode="after")
    def _some_bound(self) -> "MaterialUncertainty":
        if not self.bounds():
            raise ValueError("give a relative bound for at least one of young_modulus, damping_ratio, density "
                             "(or leave material.uncertainty out)")
        return self

    def bounds(self) -> dict[str, float]:
        """The bounds given, by parameter name."""
        return {k: float(v) for k, v in self.model_dump().items() if v is not None}


class MaterialSection(_NullIsNotGiven):
    """Linear elastic material with Rayleigh damping ``D = a_M M + a_K K``.

    Damping is given either by the coefficients (SOFA's ``EulerImplicitSolver``
    ``rayleighMass`` and ``rayleighStiffness`` are exactly ``a_M`` and ``a_K``), or by a
    damping ratio reached exactly at two frequencies or modes. The mass is a density or a
    total (SOFA's ``UniformMass totalMass``: the density becomes ``total_mass / volume``).
    A key set to null is a key not given.
    """

    young_modulus: PositiveFloat = Field(
        450e3, description="E, Pa (SoftRobots trunk: 450 kPa; youngModulus=450 in its mm-kg-s units), within the "
        "range of solids, 10 Pa to 1.2 TPa", json_schema_extra=_unit("pressure")
    )
    poisson_ratio: float = Field(0.45, gt=-1.0, lt=0.5, description="ν, in (-1, 0.5)")
    density: PositiveFloat = Field(
        1070.0, description="ρ, kg/m³ (silicone), within the range of solids, 1 to 23,000 kg/m³", json_schema_extra=_unit("density")
    )
    total_mass: float | None = Field(
        None,
        gt=0,
        description="kg: the body's mass instead of a density (ρ = total_mass / volume; SOFA UniformMass totalMass)",
        json_schema_extra=_unit("mass"),
    )
    rayleigh_mass: float | None = Field(None, ge=0, description="a_M, 1/s (SOFA EulerImplicitSolver rayleighMass)")
    rayleigh_stiffness: float | None = Field(None, ge=0, description="a_K, s (SOFA EulerImplicitSolver rayleighStiffness)")
    damping_ratio: float | None = Field(0.07, gt=0, lt=1, description="ζ at both frequencies")
    damping_frequencies: tuple[PositiveFloat, PositiveFloat] | None = Field(
        None, description="two frequencies, Hz, where ζ is met (instead of damping_modes)"
    )
    damping_modes: tuple[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1)]] = Field(
        (1, 3),
        description="two 1-based mode numbers where ζ is met; (1, 3) is the first and second "
        "bending mode of a body whose bending modes come in pairs (trunk, square beam)",
    )
    uncertainty: MaterialUncertainty | None = Field(
        None, description="relative bounds of an uncertain material, e.g. {young_modulus: 0.2, damping_ratio: 0.5}: "
        "bound and certify cover the box's vertices (method.md §4b)")

    @field_validator("young_modulus")
    @classmethod
    def _solid_modulus(cls, v: float) -> float:
        return _in_physical_range(v, YOUNG_MODULUS_RANGE_PA, "E =", "Pa")

    @field_validator("density")
    @classmethod
    def _solid_density(cls, v: float) -> float:
        return _in_physical_range(v, DENSITY_RANGE_KG_M3, "ρ =", "kg/m³")

    @model_validator(mode="after")
    def _one_damping_mode(self) -> "MaterialSection":
        if self.total_mass is not None and "density" in self.model_fields_set:
            raise ValueError("give either 'density' or 'total_mass', not both")
        coeffs = self.rayleigh_mass is not None or self.rayleigh_stiffness is not None
        if coeffs and (self.rayleigh_mass is None or self.rayleigh_stiffness is None):
            raise ValueError("give both 'rayleigh_mass' and 'rayleigh_stiffness'")
        ratio_given = {"damping_ratio", "damping_frequencies", "damping_modes"} & self.model_fields_set
        if coeffs and ratio_given:
            raise ValueError(
                "give either the Rayleigh coefficients or a damping ratio "
                f"({', '.join(sorted(ratio_given))}), not both"
            )
        if self.damping_frequencies is not None:
            lo, hi = self.damping_frequencies
            if not lo < hi:
                raise ValueError("'damping_frequencies' must be increasing")
        if self.damping_modes[0] == self.damping_modes[1]:
            raise ValueError("'damping_modes' must be two different modes")
        return self

    @property
    def uses_coefficients(self) -> bool:
        """True when Rayleigh coefficients are given explicitly."""
        return self.rayleigh_mass is not None


class CombinationSpec(_Section):
    """A derived output row: a linear combination of named rows."""

    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_.]*$")
    combination: dict[str, float] = Field(min_length=1)


OutputRow = Union[str, CombinationSpec]


class ActuationSpec(_Section):
    """Cable tensions λ = λ0 + u, N. A scalar applies to every cable; a list gives one per cable."""

    pretension: float | list[float] = Field(0.0, description="λ0, N", json_schema_extra=_unit("force"))
    tension_min: float | list[float] = Field(
        0.0, description="λ_min ≥ 0, N (cables only pull)", json_schema_extra=_unit("force")
    )
    tension_max: float | list[float] = Field(1.0, description="λ_max, N", json_schema_extra=_unit("force"))

    @model_validator(mode="after")
    def _ordered(self) -> "ActuationSpec":
        values = {k: getattr(self, k) for k in ("tension_min", "pretension", "tension_max")}
        lists = {k: len(v) for k, v in values.items() if isinstance(v, list)}
        if len(set(lists.values())) > 1:
            raise ValueError(f"the per-cable lists have different lengths: {lists}")
        m = max(lists.values(), default=1)
        per = {k: (v if isinstance(v, list) else [v] * m) for k, v in values.items()}
        for i in range(m):
            lo, mid, hi = per["tension_min"][i], per["pretension"][i], per["tension_max"][i]
            cable = f"cable {i + 1}: " if lists else ""
            if lo < 0:
                raise ValueError(f"{cable}tension_min {lo:g} N < 0: a cable only pulls")
            if not lo < hi:
                raise ValueError(f"{cable}tension_min {lo:g} N must be below tension_max {hi:g} N")
            if not lo <= mid <= hi:
                raise ValueError(f"{cable}pretension {mid:g} N must lie in [tension_min, tension_max] = "
                                 f"[{lo:g}, {hi:g}] N")
        return self


class BringYourOwnSpec(_Section):
    """A model from files (skip ``mesh``): Matrix Market or SOFA text dumps."""

    format: Literal["matrix-market", "sofa"] = Field(
        "matrix-market", description="how files with an unrecognised extension are read"
    )
    mass: Path | None = Field(None, description="M, n × n, kg")
    stiffness: Path | None = Field(None, description="K, n × n, N/m")
    damping: Path | None = Field(None, description="D, n × n, N·s/m (else Rayleigh from material)")
    cables: Path = Field(description="H, m × n")
    outputs: Path = Field(description="C, p × n, acting on the displacements")
    system_matrix: Path | None = Field(
        None, description="SOFA SparseLDLSolver dump of S = M + hD + h²K (with mass or stiffness)"
    )
    system_matrix_h: PositiveFloat | None = Field(
        None, description="the step of the system_matrix dump, s (default: assemble.h)"
    )
    output_names: list[str] | None = Field(None, description="one name per row of the outputs file")
    cable_names: list[str] | None = Field(None, description="one name per row of the cables file")


class AssembleSection(_Section):
    """Stage ``assemble``: FEM matrices and the backward-Euler descriptor model (method.md §2)."""

    h: PositiveFloat = Field(0.04, description="control/sampling period, s (paper: 25 Hz)")
    scheme: Literal["exact", "paper-eq55"] = Field(
        "exact", description="exact backward Euler, or the paper's (55) without damping force"
    )
    mass: Literal["consistent", "lumped"] = Field(
        "consistent", description="mass matrix (lumped: row sums for P1, HRZ-scaled diagonal for P2, both positive)"
    )
    element: Literal["P1", "P2"] = Field(
        DEFAULT_ELEMENT,
        description="tetrahedra: P1 (4 nodes, linear) or P2 (10 nodes, quadratic, curved on the trunk's "
        "surface; method.md §2b)",
    )
    cable_outputs: bool = Field(True, description="add a cable-displacement row per cable")
    measured: list[OutputRow] = Field(min_length=1, description="measured output rows")
    tracked: list[OutputRow] = Field(min_length=1, description="tracked output rows")
    complete_tracking: Literal["auto", "off"] = Field(
        "auto",
        description="with fewer tracked outputs than cables, add internal cable combinations tracked at 0 so the "
        "design is square (auto; fem/completion.py, method.md §6), or leave the tracking as given (off)",
    )
    actuation: ActuationSpec = ActuationSpec()
    gravity: Vec3 | None = Field(
        None, description="gravitational acceleration [gx, gy, gz], m/s² in the mesh's axes (e.g. [0, 0, -9.81]); none: no weight"
    )
    linearisation: Literal["rest", "equilibrium"] | None = Field(
        None,
        description="the state the linear model is the tangent at: the rest shape, or the equilibrium under "
        "the pretension and gravity found by Newton (method.md §10); default: the equilibrium with gravity, rest without",
    )
    linearisation_tensions: list[float] | None = Field(
        None,
        description="with linearisation 'equilibrium': the cable tensions, N, one per cable, of the equilibrium the "
        "tangent is taken at (a bent robot, as another model of it: certify.other_models); default: the pretension",
        json_schema_extra=_unit("force"),
    )
    n_modes: int = Field(6, ge=1, le=50, description="natural frequencies to report")
    source: Literal["mesh", "files"] = Field("mesh", description="from the mesh, or from files")
    files: BringYourOwnSpec | None = None

    @model_validator(mode="after")
    def _files_given(self) -> "AssembleSection":
        if self.source == "files" and self.files is None:
            raise ValueError("source 'files' needs a 'files' section")
        if self.source == "files" and self.element != DEFAULT_ELEMENT:
            raise ValueError("'element' chooses the tetrahedra assembled from a mesh; source 'files' brings its own matrices")
        has_gravity = self.gravity is not None and any(g != 0.0 for g in self.gravity)
        if has_gravity and self.linearisation == "rest":
            raise ValueError("with gravity the rest shape is not an equilibrium: linearisation must be 'equilibrium'")
        if self.source == "files" and (has_gravity or self.linearisation == "equilibrium"):
            raise ValueError("gravity and linearisation 'equilibrium' need the mesh (source 'mesh')")
        if self.linearisation_tensions is not None:
            if self.linearisation != "equilibrium":
                raise ValueError("linearisation_tensions chooses the equilibrium of linearisation 'equilibrium': "
                                 "set linearisation: equilibrium")
            if any(not (t >= 0.0) for t in self.linearisation_tensions):
                raise ValueError("linearisation_tensions: cables only pull (every tension ≥ 0 N)")
        return self

    @property
    def at_equilibrium(self) -> bool:
        """True when the linear model is the tangent at the equilibrium (method.md §10)."""
        if self.linearisation is not None:
            return self.linearisation == "equilibrium"
        return self.gravity is not None and any(g != 0.0 for g in self.gravity)


# --------------------------------------------------------------------------------------
# reduce
# --------------------------------------------------------------------------------------

ReductionMethod = Literal["irka", "bt", "pod", "modal"]


class ReduceSection(_Section):
    """Stage ``reduce`` (method.md §3): method, order and design model.

    ``order: auto`` picks the smallest of ``candidate_orders`` whose relative H2 error is
    below ``h2_rtol``, whose DC-gain singular values are within ``dc_gain_rtol`` of the full
    model's, and which has room for every mode with damping ratio below ``light_damping``
    up to ``nyquist_factor`` × the Nyquist frequency of ``assemble.h``.
    """

    method: ReductionMethod = Field("irka", description="irka (default), bt, pod or modal")
    order: int | Literal["auto"] = Field("auto", description="reduced order, or auto (criterion above)")
    candidate_orders: list[Annotated[int, Field(ge=1)]] = Field(
        [4, 6, 8, 10, 12, 14, 16, 18, 20, 24, 28, 32], min_length=1, description="orders tried by auto"
    )
    table_orders: list[Annotated[int, Field(ge=1)]] = Field(
        [2, 4, 6, 8, 10, 16, 26], min_length=1, description="orders of the H2-error table"
    )
    table_methods: list[ReductionMethod] = Field(
        ["irka", "bt", "modal"], min_length=1, description="methods compared in the H2-error table"
    )
    design: Literal["zoh", "backward-euler"] = Field(
        "zoh", description="reduce then discretise by zero-order hold (default), or the paper's backward Euler"
    )
    coordinates: Literal["balanced", "as-is"] = Field("balanced", description="coordinates of x_r")
    outputs: Literal["all", "measured", "tracked"] = Field("all", description="outputs the reduction fits")
    h2_rtol: float = Field(defaults.H2_TOL, gt=0, lt=1, description="relative H2 error the auto order must meet")
    dc_gain_rtol: float = Field(defaults.DC_RTOL, gt=0, lt=1, description="relative DC-gain singular value deviation allowed")
    light_damping: float = Field(defaults.DAMPING_THRESHOLD, gt=0, lt=1, description="damping ratio below which a mode must be kept")
    nyquist_factor: float = Field(defaults.NYQUIST_FACTOR, gt=0, le=10, description="keep lightly damped modes up to this × Nyquist")
    mode_rtol: float = Field(
        defaults.POLE_RTOL, gt=0, lt=1, description="a reduced pole within this relative frequency counts as the mode"
    )
    irka_tol: float = Field(defaults.IRKA_SHIFT_TOL, gt=0, lt=1, description="IRKA: relative shift change that ends the iteration")
    irka_max_iter: int = Field(defaults.IRKA_MAX_ITER, ge=1, le=1000, description="IRKA: iteration limit (the best iterate is kept)")
    bt_adi_tol: float = Field(defaults.ADI_RESIDUAL_TOL, ge=1e-14, le=1e-4, description="BT: low-rank ADI residual tolerance")
    bt_adi_max_steps: int = Field(defaults.ADI_MAX_STEPS, ge=1, le=2000, description="BT: ADI step limit")
    pod_seed: int = Field(0, ge=0, description="POD: seed of the snapshot inputs")
    hinf_points: int = Field(defaults.HINF_POINTS, ge=10, le=5000, description="frequency points of the H∞ sweep")
    bode_points: int = Field(40, ge=5, le=2000, description="frequency points of the singular-value plot")
    prereduce: Literal["auto", "on", "off"] = Field(
        "auto",
        description="reduce on the mass-POD basis of the impulse response first (auto: from 100k states, "
        "or when its own relative H2 error is ≤ 1e-9)",
    )
    prereduce_rtol: float = Field(
        defaults.PREREDUCE_SV_RTOL, ge=1e-16, le=1e-3, description="pre-reduction: POD singular values below this × the largest are dropped"
    )
    prereduce_max_basis: int = Field(defaults.PREREDUCE_MAX_BASIS, ge=2, le=5000, description="pre-reduction: largest basis (n × k floats)")

    @field_validator("prereduce", mode="before")
    @classmethod
    def _prereduce_yaml_bool(cls, value: Any) -> Any:
        # YAML 1.1 reads unquoted on/off as booleans
        return {True: "on", False: "off"}.get(value, value) if isinstance(value, bool) else value

    @model_validator(mode="after")
    def _orders(self) -> "ReduceSection":
        if self.method == "modal" and isinstance(self.order, int) and self.order % 2:
            raise ValueError("modal truncation needs an even order (a mode is a (v, q) pair of states)")
        return self


# --------------------------------------------------------------------------------------
# the accurate plant (shared by bound, certify, simulate) and bound
# --------------------------------------------------------------------------------------


class PlantSection(_Section):
    """The accurate full-order plant (method.md §8): the same M, D, K integrated by
    generalised-α with substeps and a zero-order-hold input, sampled every ``assemble.h``."""

    substeps: int = Field(
        defaults.DEFAULT_SUBSTEPS, ge=1, le=1000, description="integration substeps per control period (20: η within 10 % of its 40-substep value on the trunk)"
    )
    rho_inf: float = Field(
        defaults.DEFAULT_RHO_INF, ge=0, le=1, description="generalised-α spectral radius at infinity (1 = trapezoidal, no dissipation)"
    )


class BoundSection(_Section):
    """Stage ``bound`` (method.md §4, (4)–(7), (57)–(58)): sampling the workspace for η.

    The excitations are steps to the corners of the tension box, random piecewise-constant
    tensions and chirps, all within ``[tension_min, tension_max]`` of ``assemble.actuation``.
    """

    plant: Literal["accurate", "design", "nonlinear"] = Field(
        "accurate", description="simulate the accurate plant (default), the backward-Euler design model (the paper's), "
        "or the nonlinear robot (the corotational plant, method.md §10: η and c then include the nonlinearity; "
        "needs the mesh)"
    )
    nonlinear_substeps: int | None = Field(
        None, ge=1, le=1000, description="with plant 'nonlinear': generalised-α substeps per period (ρ∞ of the plant "
        "section); null: simulate/nonlinear_plant.py DEFAULT_NONLINEAR_SUBSTEPS (5)"
    )
    workers: int | None = Field(
        None, ge=0, le=256, description="with plant 'nonlinear': worker processes that integrate the trajectories "
        "(0: in the stage's own process); null: bound/nonlinear.py default_workers (the cores, at most 2)"
    )
    duration: PositiveFloat = Field(10.0, description="length of each trajectory, s")
    corners: bool = Field(True, description="include steps to the corners of the tension box")
    max_corners: int = Field(defaults.DEFAULT_MAX_CORNERS, ge=2, le=4096, description="corners used when 2^m is larger")
    n_random: int = Field(defaults.DEFAULT_N_RANDOM, ge=0, le=10000, description="random piecewise-constant trajectories")
    hold_time: PositiveFloat = Field(defaults.DEFAULT_HOLD_TIME, description="hold time of the random tensions, s")
    n_chirp: int = Field(defaults.DEFAULT_N_CHIRP, ge=0, le=10000, description="sinusoidal sweeps")
    f_min: PositiveFloat = Field(defaults.DEFAULT_F_MIN, description="lowest chirp frequency, Hz")
    f_max: PositiveFloat | None = Field(None, description="highest chirp frequency, Hz (default: Nyquist)")
    seed: int = Field(0, ge=0, description="seed of the random excitations")
    level_margin: float = Field(
        defaults.LEVEL_MARGIN, gt=0, le=1, description="workspace level c = margin × max‖x_r‖² (≤ 1: only where sampled)"
    )
    method: Literal["auto", "direct", "impulse"] = Field(
        "auto", description="direct simulation, or superposition of impulse responses from rest"
    )
    marker: str = Field("tip", description="the marker whose reachable workspace is reported")
    body_length: PositiveFloat | None = Field(
        None, description="m; default: the mesh's largest extent", json_schema_extra=LENGTH
    )

    @model_validator(mode="after")
    def _some_trajectories(self) -> "BoundSection":
        if not self.corners and self.n_random == 0 and self.n_chirp == 0:
            raise ValueError("no trajectories: enable corners or set n_random or n_chirp > 0")
        if self.f_max is not None and self.f_max <= self.f_min:
            raise ValueError("f_max must be above f_min")
        if self.plant != "nonlinear" and (self.nonlinear_substeps is not None or self.workers is not None):
            raise ValueError("'nonlinear_substeps' and 'workers' are for the nonlinear plant: set plant: nonlinear, "
                             "or leave them out")
        return self


# --------------------------------------------------------------------------------------
# synth-observer, synth-controller
# --------------------------------------------------------------------------------------

LMISolver = Literal["auto", "clarabel", "scs", "cvxopt"]
#: The controller also offers the structured solver of lmi/structured.py for (33'').
ControllerSolver = Literal["auto", "clarabel", "scs", "cvxopt", "structured"]


class ObserverSection(_Section):
    """Stage ``synth-observer``: the unknown-input PI observer by LMI (29), method.md §5."""

    decay_rate: float | Literal["search"] = Field(
        defaults.OBSERVER_DECAY_RATE, description="α_o in (0, 1): ρ(A_o − K_o C_o) < √(1 − α_o); 'search' bisects for the largest"
    )
    search_backoff: float = Field(0.8, gt=0, le=1, description="with 'search': use this fraction of the largest α_o")
    disturbance_order: int = Field(0, ge=0, le=4, description="q_d: integrators modelling d_u, minus one (0: PI observer)")
    gain_bound: PositiveFloat = Field(defaults.OBSERVER_GAIN_BOUND, description="κ of the gain bound K̃ᵀP⁻¹K̃ ≺ κ I (the authors' toolbox: 10)")
    gain_tie_break: float = Field(defaults.GAIN_TIE_BREAK, ge=0, description="weight on ‖K̃_o‖ that picks a moderate gain among the optima")
    dc_gain_rcond_tol: float = Field(defaults.DC_GAIN_RCOND_TOL, gt=0, lt=1, description="detectability: smallest/largest DC-gain singular value")
    margin: float = Field(defaults.OBSERVER_LMI_MARGIN, gt=0, lt=1, description="strict LMI margin δ (≺ −δ I)")
    solver: ControllerSolver = Field(
        "auto", description="SDP solver of (29): 'auto' picks one through cvxpy by LMI size (sdp.pick_solver); "
        "'structured': CVXOPT with the Kronecker Schur complement (lmi/structured.py), faster at small α_o")

    @field_validator("decay_rate")
    @classmethod
    def _rate(cls, v: float | str) -> float | str:
        if isinstance(v, float) and not 0 < v < 1:
            raise ValueError("must be in (0, 1) or 'search'")
        return v


class ObjectiveWeights(_Section):
    """Weights of the scalar objective of (33'): β_t, γ_t, ω_t and μ = 1/α_t."""

    beta: float = Field(1.0, ge=0, description="weight of β_t (gain from the observer error w)")
    gamma: float = Field(1.0, ge=0, description="weight of γ_t (gain from the modelling error ε)")
    omega: float = Field(1.0, ge=0, description="weight of ω_t (gain from the reference s*)")
    mu: float = Field(1.0, ge=0, description="weight of μ = 1/α_t (the tracking-error output)")


class ControllerSection(_Section):
    """Stage ``synth-controller``: the tracking controller by LMI (33'), method.md §6, §6b.

    The default law is model-following (method.md §6b): the reference model is the design model,
    driven by the shaped feedforward ``s*`` that makes its tip follow the wanted trajectory
    exactly, and the feedback acts on ``x̂_r − x_r*`` only, so it rejects what the model does not
    know (modelling error, disturbances) and is not driven by the reference.
    """

    reference: Literal["model-following", "decoupled", "plant"] = Field(
        "model-following",
        description="model-following (the design model driven by the shaped feedforward, feedback on x̂ − x*), "
        "decoupled lags per tracked output (the paper's), or the plant with the paper's law",
    )
    chain: Literal["zoh", "direct"] = Field(
        "zoh", description="decoupled: the toolbox's zero-order hold of the lag chains, or chains defined directly in discrete "
        "time (no finite zeros: exactly invertible, for simulate.shaping)"
    )
    pole_choice: Literal["slowest", "fastest"] = Field("slowest", description="decoupled: which reduced poles set the lags")
    reference_pole_factor: PositiveFloat = Field(defaults.REFERENCE_POLE_FACTOR, description="decoupled: lag poles at this × the reduced poles' real parts")
    decay_rate: float = Field(defaults.CONTROLLER_DECAY_RATE, ge=0, lt=1, description="α_c: ρ(A_c − B̄K_c) < √(1 − α_c)")
    gain_bound: PositiveFloat = Field(defaults.CONTROLLER_GAIN_BOUND, description="κ_c: ‖B_r K_c‖ < √κ_c in B_r-orthonormal coordinates")
    effort_penalty: float = Field(0.0, ge=0, description="ρ_u: control-effort rows in the performance output")
    uncertainty: Literal["complement", "full"] = Field("complement", description="ε through B_r⊥ (paper) or the whole ρ")
    objective_weights: ObjectiveWeights = ObjectiveWeights()
    structure: Literal["full", "block-diagonal"] = Field(
        "full", description="full X_t (33'), or the paper's literal block-diagonal (33), infeasible with integral action"
    )
    feedforward: bool = Field(
        False, description="decoupled/plant: u_ff = N s* with B_r N = B_r* (beyond the paper); the model-following law always has its feedforward"
    )
    condition_bound: float = Field(
        defaults.CONDITION_BOUND, gt=1, le=1e8,
        description="x̄ of t I ⪯ X_t ⪯ x̄ t I: the optimum of (33') is not attained without it and sits on it (lmi/controller.py)",
    )
    margin: float = Field(defaults.CONTROLLER_LMI_MARGIN, gt=0, lt=1, description="strict LMI margin")
    solver: ControllerSolver = Field(
        "auto",
        description="SDP solver of (33''): 'auto' = 'structured' (CVXOPT with the Kronecker Schur complement, lmi/structured.py; cvxpy's path if it fails), or one through cvxpy",
    )

    @model_validator(mode="after")
    def _law(self) -> "ControllerSection":
        if self.reference == "model-following":
            if self.structure != "full":
                raise ValueError("the model-following law is designed with structure 'full' (33') only")
            if self.feedforward:
                raise ValueError("'feedforward' is for the decoupled and plant references: the "
                                 "model-following law always applies its feedforward s*")
        return self


# --------------------------------------------------------------------------------------
# certify
# --------------------------------------------------------------------------------------


class OtherModel(_Section):
    """Another model of the same robot that the design is checked on (a finer mesh, another
    element, another material). Give ``overrides`` (merged into this config's ``mesh``,
    ``material`` and ``assemble`` sections; the model is meshed and assembled into
    ``<out>/models/<name>``), or ``config`` (another config file's robot), or ``artifact``
    (an ``assemble`` artifact, model.h5). Its cables and outputs must have the design's names."""

    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_-]*$", description="the model's name in the verdict")
    overrides: dict[str, Any] | None = Field(
        None, description="sections mesh / material / assemble to change, e.g. {mesh: {trunk: {refinement: 2.0}}}"
    )
    config: Path | None = Field(None, description="a config file whose robot is the model; relative to this config")
    artifact: Path | None = Field(None, description="an assemble artifact (model.h5); relative to this config")

    @model_validator(mode="after")
    def _one_source(self) -> "OtherModel":
        given = [k for k in ("overrides", "config", "artifact") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of 'overrides', 'config', 'artifact' (got {given or 'none'})")
        if self.overrides is not None:
            bad = sorted(set(self.overrides) - {"mesh", "material", "assemble"})
            if bad:
                raise ValueError(f"overrides may change mesh, material and assemble only, not {bad}")
        return self


class CertifySection(_Section):
    """Stage ``certify`` (method.md §7, §9): the ISS certificate (35), the manifold (41) and
    the full-order spectral radii, on the model and on other models of the same robot."""

    alpha: float | None = Field(None, gt=0, lt=1, description="fix α of (35); default: searched over (0, 1 − ρ(G)²)")
    alpha_tol: float = Field(defaults.ALPHA_TOL, gt=0, lt=1, description="α search tolerance, relative to 1 − ρ(G)²")
    normalisation: Literal["tight", "paper"] = Field(
        "tight", description="verdict on TᵀPT ⪰ diag(I_r, 0) (tight, default) or the paper's λ_min(TᵀPT)"
    )
    variant: Literal["optimise", "fixed"] = Field(
        "optimise", description="minimise the radius, or the authors' toolbox check (α = 0.05, ω = 1, γ = 7)"
    )
    solver: Literal["stein", "clarabel", "scs", "cvxopt"] = Field(
        "stein", description="(35) for fixed α through Stein equations (default), or an SDP solver"
    )
    margin: float = Field(defaults.VERIFY_MARGIN_REL, ge=0, le=1e-4, description="margin of the rigorous re-check, per row after exact scaling")
    s_bar: float | None = Field(
        None, ge=0, description="largest reference ‖s*‖, m; default: from the simulate scenarios", json_schema_extra=LENGTH
    )
    with_l1: bool = Field(True, description="also report the ℓ1 impulse-response bound (a start at rest)")
    arpack_k: int = Field(6, ge=1, le=50, description="eigenvalues sought by ARPACK")
    arpack_tol: float = Field(defaults.ARPACK_TOL, gt=0, lt=1e-2, description="ARPACK tolerance")
    spectral_method: Literal["auto", "modal", "arpack"] = Field(
        "auto",
        description="the robot's closed loop: the exact zero-order-hold modal plant, every eigenvalue (model/modal_plant.py; "
        "needs Rayleigh damping), or ARPACK on the generalised-α plant; auto: modal when the damping is Rayleigh",
    )
    other_models: list[OtherModel] = Field(
        [], description="other models of the same robot the design must also hold on (verdict table)"
    )


# --------------------------------------------------------------------------------------
# tune
# --------------------------------------------------------------------------------------


DecayRate = Annotated[float, Field(gt=0, lt=1)]


class TuneSection(_Section):
    """Stage ``tune``: the automatic design search (softtrack_cli/tune/). The coarse grid pairs
    every observer decay rate with every controller decay rate, the other choices at their
    defaults; each refinement round halves the decay-rate step around the fastest certified
    candidate and moves each other choice one notch of its list. ``softtrack run`` uses the
    search's choice when the config sets none of observer.decay_rate, disturbance_order,
    gain_bound and controller.decay_rate, gain_bound, effort_penalty, condition_bound,
    reference_pole_factor."""

    enabled: Literal["auto", "off"] = Field(
        "auto", description="auto: run searches the design when the config leaves it free (above); off: never"
    )
    observer_decay_rates: list[DecayRate] = Field(
        list(tune_space.OBSERVER_DECAY_RATES), min_length=1, description="α_o of the coarse grid"
    )
    controller_decay_rates: list[DecayRate] = Field(
        list(tune_space.CONTROLLER_DECAY_RATES), min_length=1, description="α_c of the coarse grid"
    )
    disturbance_orders: list[Annotated[int, Field(ge=0, le=4)]] = Field(
        list(tune_space.DISTURBANCE_ORDERS), min_length=1, description="q_d tried around the incumbent"
    )
    observer_gain_bounds: list[PositiveFloat] = Field(
        list(tune_space.OBSERVER_GAIN_BOUNDS), min_length=1, description="observer κ tried around the incumbent"
    )
    controller_gain_bounds: list[PositiveFloat] = Field(
        list(tune_space.CONTROLLER_GAIN_BOUNDS), min_length=1, description="controller κ_c tried around the incumbent"
    )
    effort_penalties: list[Annotated[float, Field(ge=0)]] = Field(
        list(tune_space.EFFORT_PENALTIES), min_length=1, description="ρ_u tried around the incumbent"
    )
    condition_bounds: list[Annotated[float, Field(gt=1, le=1e8)]] = Field(
        list(tune_space.CONDITION_BOUNDS), min_length=1, description="x̄ of X_t tried around the incumbent"
    )
    reference_pole_factors: list[PositiveFloat] = Field(
        list(tune_space.REFERENCE_POLE_FACTORS), min_length=1,
        description="decoupled law: reference-model pole factors tried around the incumbent"
    )
    rounds: int = Field(tune_space.REFINEMENT_ROUNDS, ge=0, le=6, description="refinement rounds after the coarse grid")
    incumbents: int = Field(
        tune_space.INCUMBENTS, ge=1, le=8,
        description="places refined per round: the fastest certified candidate on the robot, the fastest on every "
        "model, then the next fastest",
    )
    fastest_on: Literal["robot", "every-model"] = Field(
        "robot", description="the chosen design is the certified one with the fastest push recovery on the robot's "
        "plant (then settling, worst over the models), or worst over every model (softtrack_cli/tune/pareto.py)",
    )
    tracking_limit: PositiveFloat | None = Field(
        tune_space.TRACKING_LIMIT,
        description="the chosen design keeps the tip's RMS error to the wanted trajectories within this, % of their "
        "size, on every model of the robot (the candidates that do come first); null: no limit",
    )
    radius_limit: Annotated[float, Field(gt=0, lt=1)] | None = Field(
        tune_space.RADIUS_LIMIT,
        description="the chosen design keeps the full-order spectral radius within this on every model of the robot "
        "(a margin to the unit circle; the candidates that do come first); null: no limit",
    )
    refined_model: float | None = Field(
        2.0, gt=1, le=4,
        description="when certify.other_models is empty: also check every candidate on this config's mesh refined by "
        "this factor (trunk refinement, box divisions, surface element size; an imported mesh is not refined); null: no",
    )


# --------------------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------------------


MoveTime = Union[PositiveFloat, Literal["auto"]]


class PointToPointSpec(_Section):
    """Point-to-point moves through tip targets (Fig. 7, 8)."""

    targets: list[Vec3] = Field(
        min_length=1, description="tip displacements from rest, m, visited in turn", json_schema_extra=LENGTH
    )
    hold: PositiveFloat = Field(6.0, description="time at each target, s")
    lead: float = Field(defaults.SCENARIO_LEAD, ge=0, description="time at rest before the first move, s")
    move_time: MoveTime | None = Field(
        "auto",
        description="each move is a minimum-jerk transition of this duration, s; auto: the shortest whole number of "
        "periods (at least 2) whose shaped input stays within the tension limits; null: steps (the paper's)",
    )


class PushSpec(_Section):
    """A push of the tip once on target (Fig. 7)."""

    target: Vec3 = Field(description="tip displacement held during the push, m", json_schema_extra=LENGTH)
    force: Vec3 = Field(description="force on the tip marker, N", json_schema_extra=_unit("force"))
    duration: PositiveFloat = Field(0.2, description="how long the force acts, s")
    settle: PositiveFloat = Field(defaults.PUSH_SETTLE, description="time on target before the push, s")
    after: PositiveFloat = Field(defaults.PUSH_AFTER, description="time after the push, s")
    move_time: MoveTime | None = Field("auto", description="the approach to the target, as point_to_point.move_time")


class SinusoidSpec(_Section):
    """Sinusoidal tracking along one axis, the others held at 0 (Fig. 9)."""

    amplitude: PositiveFloat = Field(0.005, description="m", json_schema_extra=LENGTH)
    frequency: PositiveFloat = Field(0.2, description="Hz, below Nyquist")
    duration: PositiveFloat = Field(10.0, description="s")
    axis: Literal["x", "y", "z"] = "x"
    lead: float = Field(defaults.SCENARIO_LEAD, ge=0, description="time at rest before the sine starts, s")


class BeyondSpec(_Section):
    """A target beyond the linear workspace (Fig. 10, 11)."""

    direction: Vec3 = Field((1.0, 0.0, 0.0), description="direction of the target from rest")
    factor: float = Field(defaults.BEYOND_FACTOR, gt=1, description="target distance as a multiple of the reachable one")
    hold: PositiveFloat = Field(3.0, description="s")


OutputName = Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_.]*$")]


class _TrajectoryBase(_Section):
    """Common keys of a wanted trajectory (simulate.trajectories)."""

    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_-]*$", description="the trajectory's name (plots, metrics)")
    lead: float = Field(defaults.SCENARIO_LEAD, ge=0, description="time at rest first, s")
    lead_in: float = Field(
        1.0, ge=0, description="a C² quintic from rest to the trajectory's start (position, velocity, acceleration), s"
    )
    allow_saturation: bool = Field(
        False, description="run it even when its shaped input leaves the tension limits (a warning instead of an error)"
    )


class SineTrajectory(_TrajectoryBase):
    """``centre + amplitude sin(2π f t)`` on one tracked output."""

    kind: Literal["sine"]
    axes: list[OutputName] = Field(["tip.x"], min_length=1, max_length=1, description="the tracked output")
    amplitude: PositiveFloat = Field(description="m", json_schema_extra=LENGTH)
    frequency: PositiveFloat = Field(description="Hz, below Nyquist")
    duration: PositiveFloat = Field(10.0, description="s")
    centre: float = Field(0.0, description="offset from rest, m", json_schema_extra=LENGTH)


class CircleTrajectory(_TrajectoryBase):
    """A circle in the plane of two tracked outputs, from ``centre + (R, 0)``, counter-clockwise."""

    kind: Literal["circle"]
    axes: list[OutputName] = Field(["tip.x", "tip.y"], min_length=2, max_length=2, description="the plane")
    radius: PositiveFloat = Field(description="m", json_schema_extra=LENGTH)
    period: PositiveFloat = Field(description="s per turn")
    repetitions: PositiveFloat = Field(1.0, description="turns")
    centre: tuple[float, float] = Field((0.0, 0.0), description="offset from rest in the plane, m", json_schema_extra=LENGTH)


class Figure8Trajectory(_TrajectoryBase):
    """The Lissajous 1:2 figure-8 ``centre + (a sin θ, b sin 2θ)`` in the plane of two tracked outputs."""

    kind: Literal["figure8"]
    axes: list[OutputName] = Field(["tip.x", "tip.y"], min_length=2, max_length=2, description="the plane")
    size: tuple[PositiveFloat, PositiveFloat] = Field(
        description="half-widths (a, b) along the two axes, m", json_schema_extra=LENGTH)
    period: PositiveFloat = Field(description="s per figure")
    repetitions: PositiveFloat = Field(1.0, description="figures")
    centre: tuple[float, float] = Field((0.0, 0.0), description="offset from rest in the plane, m", json_schema_extra=LENGTH)


class MoveTrajectory(_TrajectoryBase):
    """A minimum-jerk point-to-point move from rest, then held."""

    kind: Literal["minimum-jerk"]
    axes: list[OutputName] = Field(["tip.x", "tip.y", "tip.z"], min_length=1, description="the tracked outputs moved")
    target: list[float] = Field(min_length=1, description="one value per axis, m", json_schema_extra=LENGTH)
    move_time: PositiveFloat = Field(description="duration of the move, s")
    hold: PositiveFloat = Field(2.0, description="time held at the target, s")

    @model_validator(mode="after")
    def _sizes(self) -> "MoveTrajectory":
        if len(self.target) != len(self.axes):
            raise ValueError(f"'target' has {len(self.target)} values for {len(self.axes)} axes")
        return self


class WaypointTrajectory(_TrajectoryBase):
    """Waypoints joined by a C² cubic spline under speed and acceleration limits."""

    kind: Literal["waypoints"]
    axes: list[OutputName] = Field(["tip.x", "tip.y", "tip.z"], min_length=1, description="the tracked outputs")
    points: list[list[float]] = Field(min_length=2, description="waypoints, one value per axis each, m", json_schema_extra=LENGTH)
    times: list[float] | None = Field(None, description="s, increasing from 0; default: chosen from the limits")
    max_speed: PositiveFloat | None = Field(None, description="m/s", json_schema_extra=LENGTH)
    max_acceleration: PositiveFloat | None = Field(None, description="m/s²", json_schema_extra=LENGTH)

    @model_validator(mode="after")
    def _sizes(self) -> "WaypointTrajectory":
        bad = [i for i, p in enumerate(self.points) if len(p) != len(self.axes)]
        if bad:
            raise ValueError(f"waypoint {bad[0]} has {len(self.points[bad[0]])} values for {len(self.axes)} axes")
        if self.times is not None and len(self.times) != len(self.points):
            raise ValueError(f"'times' has {len(self.times)} values for {len(self.points)} waypoints")
        if self.times is None and self.max_speed is None and self.max_acceleration is None:
            raise ValueError("without 'times', give max_speed or max_acceleration")
        return self


class TrajectoryUnits(_Section):
    """Units of a trajectory file's columns (converted to SI on load)."""

    time: Literal["s", "ms"] = Field("s", description="time column")
    length: Literal["m", "cm", "mm", "um"] = Field("m", description="tip coordinates")


class FileTrajectory(_TrajectoryBase):
    """A time series from a file: CSV with a header (``t, tip.x, ...``), NPZ or HDF5 arrays.

    Resampled to ``assemble.h`` by a C² cubic spline through its samples (not-a-knot ends), or
    taken as it is when sampled at ``h`` already; the time column is shifted to start at 0.
    """

    kind: Literal["file"]
    path: Path = Field(description="the file; relative to the config file")
    format: Literal["auto", "csv", "npz", "hdf5"] = Field("auto", description="auto: from the extension")
    units: TrajectoryUnits = TrajectoryUnits()
    time_column: str = Field("t", description="name of the time column / array / dataset")
    group: str | None = Field(None, description="HDF5: the group holding the datasets")


TrajectorySpec = Annotated[
    Union[SineTrajectory, CircleTrajectory, Figure8Trajectory, MoveTrajectory, WaypointTrajectory, FileTrajectory],
    Field(discriminator="kind"),
]


class ShapingSpec(_Section):
    """Exact reference shaping (method.md §6b; lmi/shaping.py)."""

    enabled: bool = Field(
        False, description="decoupled reference: shape s* so that its output is the wanted trajectory (needs controller.chain: "
        "direct); off, s* is the wanted output (the paper's). The model-following law is always shaped"
    )
    tension_margin: float = Field(
        0.01, ge=0, description="kept inside the tension limits for the feedback, N", json_schema_extra=_unit("force")
    )
    internal_rows: bool = Field(
        True, description="let the references of internal tracked rows (cable combinations, wanted 0) keep the tensions within limits"
    )


class SimulateSection(_Section):
    """Stage ``simulate`` (method.md §8): scenarios on the full-order plant, with tension
    limits, anti-windup and the open-loop inverse-model baseline."""

    plant: Literal["accurate", "backward-euler"] = Field("accurate", description="full-order plant: accurate (default) or the design model")
    nonlinear: bool = Field(
        False,
        description="also run every scenario and trajectory on the nonlinear robot: the corotational full-order plant "
        "from the mesh, at its equilibrium under the pretension and gravity (method.md §10); its metrics and curves "
        "beside the linear plant's. The certificate covers the linear plant only. Needs assemble.source: mesh",
    )
    nonlinear_substeps: int | None = Field(
        None, ge=1, le=1000,
        description="generalised-α substeps per period of the nonlinear plant (ρ∞ of the plant section); "
        "null: simulate/nonlinear_plant.py DEFAULT_NONLINEAR_SUBSTEPS (5: its integrator error is 0.1 % of the motion "
        "on the trunk, method.md §10)",
    )
    fast: bool = Field(
        True, description="run the same plant from rest by convolution with its sampled impulse responses (exact to impulse_tol)"
    )
    impulse_tol: float = Field(defaults.IMPULSE_TOL, gt=0, le=1e-3, description="relative energy where the impulse responses are cut")
    anti_windup: Literal["back-calculation", "conditional", "none"] = Field(DEFAULT_ANTI_WINDUP, description="integrator anti-windup")
    back_calculation_gain: float = Field(DEFAULT_BACK_CALCULATION_GAIN, gt=0, lt=2, description="1 removes the saturated part in one sample")
    feedforward: bool | None = Field(
        None, description="apply u_ff = N s*; null: as designed (always for the model-following law)"
    )
    noise_std: float = Field(
        0.0, ge=0, description="measurement noise standard deviation, output units (m)", json_schema_extra=LENGTH
    )
    seed: int = Field(0, ge=0, description="seed of the noise")
    marker: str = Field("tip", description="marker pushed and reported")
    open_loop_baseline: bool = Field(True, description="also run the open-loop static-inverse baseline (Fig. 5, 6)")
    manifold_radius_sq: PositiveFloat | None = Field(None, description="check ‖x_r‖² against this radius (from certify)")
    shaping: ShapingSpec = ShapingSpec()
    point_to_point: PointToPointSpec | None = PointToPointSpec(targets=[(0.005, 0.0, 0.0), (0.0, 0.005, 0.0)])
    push: PushSpec | None = PushSpec(target=(0.005, 0.0, 0.0), force=(0.0, 0.015, 0.0))
    sinusoid: SinusoidSpec | None = SinusoidSpec()
    beyond_workspace: BeyondSpec | None = BeyondSpec()
    trajectories: list[TrajectorySpec] = Field(
        [], description="wanted trajectories: sine, circle, figure8, minimum-jerk, waypoints, file (see their keys)"
    )

    @model_validator(mode="after")
    def _names(self) -> "SimulateSection":
        names = [t.name for t in self.trajectories]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"trajectory names must be unique: {', '.join(dup)} repeated")
        builtin = {"point-to-point", "push", "sinusoid", "beyond-workspace"} & set(names)
        if builtin:
            raise ValueError(f"trajectory name {sorted(builtin)[0]!r} is a built-in scenario's")
        if self.nonlinear_substeps is not None and not self.nonlinear:
            raise ValueError("'nonlinear_substeps' is for the nonlinear plant: set nonlinear: true, or leave it out")
        return self


# --------------------------------------------------------------------------------------
# export (the controller for a robot)
# --------------------------------------------------------------------------------------


class SceneUnits(_Section):
    """The units of the SOFA scene the exported SofaPython3 controller runs in (the bundle
    and every other export are SI)."""

    length: Literal[tuple(LENGTH_UNITS)] = Field("mm", description="scene length unit (SoftRobots scenes: mm)")
    mass: Literal[tuple(MASS_UNITS)] = Field("kg", description="scene mass unit (SoftRobots scenes: kg, so forces in mN)")


class ExportSection(_Section):
    """Stage ``export`` (docs/runtime.md): the controller bundle ``controller_bundle.json``,
    the shaped references of the scenarios, and the files of ``formats``. An uncertified
    design is refused for any format unless ``allow_uncertified``."""

    formats: list[Literal["c", "matlab", "sofa", "ros2"]] = Field(
        [], description="files written beside the bundle: c (C99 header and source), matlab (.mat and a .m step), "
        "sofa (a SofaPython3 controller), ros2 (a parameters YAML); `softtrack export --format` overrides it")
    allow_uncertified: bool = Field(
        False, description="export a design that is not certified for the robot (every file then says so in its header)")
    references: bool = Field(
        True, description="write controller_references.json: the shaped s* of every scenario, for the runtime's "
        "step_with_s_star (the internal-row shaping is offline only)")
    c_prefix: str = Field("softtrack", pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
                          description="prefix of the C file names, types and functions")
    ros2_node: str = Field("softtrack_controller", pattern=r"^[A-Za-z][A-Za-z0-9_]*$",
                           description="the node name of the ROS 2 parameters file")
    scene_units: SceneUnits = SceneUnits()

    @field_validator("formats")
    @classmethod
    def _unique(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError(f"a format is listed twice: {v}")
        return v


# --------------------------------------------------------------------------------------
# check (softtrack run --check DIR)
# --------------------------------------------------------------------------------------


class CheckSection(_Section):
    """``softtrack run --check DIR``: how far regenerated gains and certificate may drift
    from the committed ones (docs/ci.md). A matrix's relative change is
    ‖new − old‖_F / ‖old‖_F; a scalar's |new − old| / |old|. Verdicts, booleans, integers
    and names must match exactly. Not part of any stage's provenance."""

    gains_rtol: float = Field(
        1e-6, gt=0, lt=1,
        description="gain matrices (K_o, L, L*, L_i, N), reference model, γ_o: a rerun in one environment "
        "is bit-identical, and the SDP solvers stop at gaps of about 1e-8; 1e-6 leaves room for solver-level "
        "noise and still sees any model change (see docs/ci.md on BLAS threads)",
    )
    iss_rtol: float = Field(
        1e-3, gt=0, lt=1,
        description="ISS coefficients α, γ, ω, radii, workspace percentages, η, c and the output errors "
        "of the certificate: α is bisected to certify.alpha_tol (default 1e-3), and γ, ω, radii follow α",
    )
    spectral_radius_rtol: float = Field(
        1e-6, gt=0, lt=1,
        description="full-order closed-loop spectral radii: ARPACK converges them to certify.arpack_tol (1e-8)",
    )


# --------------------------------------------------------------------------------------
# convergence (a report, not a pipeline stage)
# --------------------------------------------------------------------------------------


class ConvergenceSection(_Section):
    """``softtrack convergence CONFIG``: P1 and P2 on a sequence of meshes, observed orders and
    Richardson estimates (method.md §2c). A refinement scales the config's own mesh: the trunk's
    ``refinement``, the box's ``divisions``; an imported or surface mesh is studied as given
    (P1 against P2 on it, no extrapolation)."""

    p1_refinements: list[float] = Field(
        [1.0, 4 / 3, 5 / 3], min_length=1, max_length=6,
        description="mesh scale factors for P1, increasing (three give an observed order); on the trunk "
        "choose factors that scale its 3 rings and 41 layers alike (k/3: 3, 4, 5 rings)",
    )
    p2_refinements: list[float] = Field(
        [1 / 3, 2 / 3, 1.0], min_length=1, max_length=6,
        description="mesh scale factors for P2, increasing (P2 has about 7 times the nodes of P1 on one "
        "mesh): 1, 2 and 3 rings",
    )
    n_modes: int = Field(4, ge=1, le=20, description="natural frequencies per model")
    marker: str = Field("tip", description="the marker whose static displacement is reported")
    step: PositiveFloat = Field(
        1.0, description="tension step on each cable in turn, N, on top of every cable's pretension"
    )

    @model_validator(mode="after")
    def _increasing(self) -> "ConvergenceSection":
        for name in ("p1_refinements", "p2_refinements"):
            v = getattr(self, name)
            if any(not 0 < f <= 20 for f in v):
                raise ValueError(f"'{name}' must be factors in (0, 20], got {v}")
            if any(b <= a for a, b in zip(v, v[1:])):
                raise ValueError(f"'{name}' must be increasing, got {v}")
        return self


# --------------------------------------------------------------------------------------
# the whole file
# --------------------------------------------------------------------------------------


class LimitsSection(_Section):
    """How large a model softtrack builds (checked before meshing, from the mesh's own size:
    mesh/budget.py). Not part of any stage's provenance: raising a limit recomputes nothing."""

    max_nodes: int = Field(
        DEFAULT_MAX_NODES, ge=1,
        description="largest finite-element model, nodes (vertices, and mid-edge nodes for P2); the trunk at "
        "refinement 4.4 has about 1e5",
    )
    max_memory_gb: float | None = Field(
        None, gt=0, description="largest estimated peak memory of a stage, GB; default: this machine's physical memory"
    )


class UnitsSection(_Section):
    """The units the config is written in (a SOFA scene's). Every key with a dimension
    (marked "converts" in this reference) is converted to SI on load; defaults are SI.
    Once loaded, a config is SI throughout and this section reads m, kg, s."""

    length: Literal[tuple(LENGTH_UNITS)] = Field("m", description="length unit: m, cm or mm (SoftRobots scenes: mm)")
    mass: Literal[tuple(MASS_UNITS)] = Field("kg", description="mass unit: kg or g (SoftRobots scenes: kg)")
    time: Literal[tuple(TIME_UNITS)] = Field("s", description="time unit: s (SOFA's dt is in s)")


class PipelineConfig(_Section):
    """The whole pipeline config."""

    name: str = Field("robot", description="a name for the robot, used in reports")
    units: UnitsSection = UnitsSection()
    output_dir: Path | None = Field(
        None, description="artifact folder; default build/<config name>, relative to cwd"
    )
    mesh: MeshSection = MeshSection()
    material: MaterialSection = MaterialSection()
    assemble: AssembleSection
    reduce: ReduceSection = ReduceSection()
    plant: PlantSection = PlantSection()
    bound: BoundSection = BoundSection()
    observer: ObserverSection = ObserverSection()
    controller: ControllerSection = ControllerSection()
    certify: CertifySection = CertifySection()
    tune: TuneSection = TuneSection()
    simulate: SimulateSection = SimulateSection()
    export: ExportSection = ExportSection()
    check: CheckSection = CheckSection()
    convergence: ConvergenceSection = ConvergenceSection()
    limits: LimitsSection = LimitsSection()

    @model_validator(mode="before")
    @classmethod
    def _states_its_body(cls, data: Any) -> Any:
        # the default body is the paper's trunk; a config that forgets its mesh would silently
        # design a controller for that trunk
        assemble = data.get("assemble") if isinstance(data, dict) else None
        from_files = isinstance(assemble, dict) and assemble.get("source") == "files"
        if isinstance(data, dict) and data.get("mesh") is None and not from_files:
            raise ValueError("no 'mesh' section: a config must state its body (mesh: {source: trunk} for the paper's "
                             "trunk, box, import or surface; or assemble.source: files)")
        return data

    @model_validator(mode="before")
    @classmethod
    def _to_si(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        units, assemble = data.get("units"), data.get("assemble")
        if (
            isinstance(units, dict) and units.get("mass", "kg") != "kg"
            and isinstance(assemble, dict) and assemble.get("source") == "files"
        ):
            raise ValueError(
                "matrix files (assemble.source: files) are read in kg and N/m; a SOFA dump of a scene in "
                "mm, kg and s already is (state the scene's mass unit as kg)"
            )
        return convert_to_si(cls, data)

    def section(self, *names: str) -> dict[str, Any]:
        """The named sections as plain JSON-able dicts (what provenance hashes)."""
        dumped = self.model_dump(mode="json", by_alias=True)
        # the material box is not part of the model: mesh and assemble do not depend on it,
        # the stages that measure and check the box name it as "material.uncertainty"
        uncertainty = dumped["material"].pop("uncertainty", None)
        return {name: uncertainty if name == "material.uncertainty" else dumped[name] for name in names}


def _format_loc(loc: tuple[Any, ...]) -> str:
    parts = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif item in ("function-after", "function-before") or str(item).startswith(
            ("function-", "tagged-union", "union[")
        ):
            continue
        else:
            parts.append((" -> " if parts else "") + str(item))
    return "".join(parts)


def format_validation_error(exc: ValidationError, source: str) -> str:
    """Turn a pydantic error into located, readable lines."""
    lines = [f"{source}: invalid config"]
    seen = set()
    for err in exc.errors():
        loc = tuple(x for x in err["loc"] if not (isinstance(x, str) and x in ("str", "CombinationSpec")))
        key = _format_loc(loc) or "(top level)"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; see docs/config.md for the allowed keys)"
        elif err["type"] == "missing":
            msg = "required key is missing"
        if "input" in err and err["type"] not in ("missing", "extra_forbidden"):
            shown = repr(err["input"])
            if len(shown) < 60:
                msg += f" (got {shown})"
        line = f"  [{key}] {msg}"
        if line not in seen:
            seen.add(line)
            lines.append(line)
    return "\n".join(lines)


def load_config(path: Path) -> tuple[PipelineConfig, Path]:
    """Load and validate a pipeline config.

    Parameters
    ----------
    path : Path
        The YAML file.

    Returns
    -------
    config : PipelineConfig
    base_dir : Path
        The config file's folder (relative paths inside the config are relative to it).

    Raises
    ------
    ConfigError
        Missing or unreadable file, a folder, bad YAML, a duplicate key, a document that
        expands too far (aliases), or a schema violation (with key paths).
    """
    from .yaml_load import load_yaml_file

    path = Path(path)
    raw = load_yaml_file(path)  # duplicate keys and alias bombs refused (yaml_load.py)
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the config must be a mapping of sections, got {type(raw).__name__}")
    try:
        config = PipelineConfig.model_validate(raw)
    except ValidationError as exc:
        message = format_validation_error(exc, str(path))
        if not is_si(raw):
            message += "\n  (values are shown in SI, converted from the config's units)"
        raise ConfigError(message) from None
    return config, path.resolve().parent
