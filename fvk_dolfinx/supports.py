"""How a plate is held: its edges (free, clamped, simply supported), pins, the rigid modes
they must remove, the Dirichlet conditions, and the plate's boundary as segments.

docs/theory.md, "Boundary conditions and rigid modes". The functions take the plate (an
:class:`~fvk_dolfinx.plate.FvKPlate`, of which they read public attributes only) or its mesh
and geometry; :class:`~fvk_dolfinx.plate.FvKPlate` calls them while it is built and offers
the boundary queries (``edge_tags``, ``boundary_chords``, ``curve_vertices``) as methods.
"""

from __future__ import annotations

from collections.abc import Sequence

import dolfinx
import numpy as np
from dolfinx import fem

from fvk_dolfinx import compat
from fvk_dolfinx.utils import (
    boundary_segments,
    bounding_box,
    facet_segments,
    global_max,
    global_sum,
    owned_cells_near,
    point_segment_distances,
)

__all__ = [
    "EDGE_KINDS",
    "MeshGeometry",
    "boundary_chords",
    "boundary_conditions",
    "check_edges",
    "check_point_terms",
    "curve_vertices",
    "edge_facets",
    "edge_tags",
    "extent",
    "known_names",
]

EDGE_KINDS = ("free", "clamped", "simply_supported")
_ON_FIELD = {"deflection": "on the deflection w", "airy": "on the Airy function Phi"}


class MeshGeometry:
    """A geometry made from a bare dolfinx mesh: one boundary edge named "boundary"."""

    def __init__(self, mesh: dolfinx.mesh.Mesh):
        self.mesh = mesh
        tdim = mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        self.facet_tags = dolfinx.mesh.meshtags(
            mesh, tdim - 1, facets, np.full(len(facets), 1, dtype=np.int32))
        self.cell_tags = None
        self.edges = {"boundary": 1}
        self.curves: dict[str, int] = {}
        self.regions: dict[str, int] = {}
        self.points: dict[str, np.ndarray] = {}


def known_names(kind: str, table: dict) -> str:
    """The names of a geometry's table (points, edges, ...) for an error message."""
    return ", ".join(sorted(table)) or f"(the geometry has no {kind})"


def extent(mesh: dolfinx.mesh.Mesh) -> tuple[np.ndarray, float]:
    """Centre and diagonal of the mesh's bounding box (collective): the plate's size, the
    scale of its geometric tolerances."""
    lo, hi = bounding_box(mesh)
    return 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))


# --- edges -----------------------------------------------------------------------------------
def check_edges(geometry, edges: dict[str, str]) -> dict[str, str]:
    """Every edge of the geometry -> its kind (unnamed edges are free); ValueError for an
    unknown edge or kind."""
    known = geometry.edges
    for name, kind in edges.items():
        if name not in known:
            raise ValueError(f"unknown edge {name!r}; the geometry's edges are: "
                             f"{known_names('edges', known)}")
        if kind not in EDGE_KINDS:
            raise ValueError(f"edge {name!r}: unknown condition {kind!r}; allowed: "
                             f"{', '.join(EDGE_KINDS)}")
    return {name: edges.get(name, "free") for name in known}


def edge_tags(geometry, edge_kinds: dict[str, str], kinds: Sequence[str]) -> tuple[int, ...]:
    """The facet tags of the edges of the given kinds."""
    return tuple(geometry.edges[n] for n, k in edge_kinds.items() if k in kinds)


def edge_facets(geometry, edge_kinds: dict[str, str], kinds: Sequence[str]) -> np.ndarray:
    """The local facets of the edges of the given kinds."""
    ft = geometry.facet_tags
    return ft.indices[np.isin(ft.values, edge_tags(geometry, edge_kinds, kinds))].astype(np.int32)


def _tagged_facets(geometry, tag: int) -> np.ndarray:
    ft = geometry.facet_tags
    return ft.indices[ft.values == tag].astype(np.int32)


def _facet_tag_of(mesh: dolfinx.mesh.Mesh, facet_tags) -> np.ndarray:
    """The tag of every local facet (-1: none)."""
    imap = mesh.topology.index_map(mesh.topology.dim - 1)
    tag_of = np.full(imap.size_local + imap.num_ghosts, -1, dtype=np.int64)
    tag_of[facet_tags.indices] = facet_tags.values
    return tag_of


# --- the boundary as segments ----------------------------------------------------------------
def boundary_chords(mesh: dolfinx.mesh.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """The whole boundary (every rank's facets, once) as segments (n, 2, 2), and for each the
    distance within which a point outside it still counts as on the true boundary.

    That distance is the chord's sagitta on a curved boundary: the facet of length l between
    boundary vertices where the boundary turns by theta is a chord of a circle of radius about
    l/theta, l theta / 8 away from it at its middle; used with a factor 1.5 for uneven facets.
    Turns above 30 degrees are corners of the true domain (no tolerance), and straight edges
    get 1e-10 x the plate size (round-off). Collective.
    """
    segs = boundary_segments(mesh)[0]
    size = extent(mesh)[1]
    key = np.round(segs / (1e-9 * size)).astype(np.int64).reshape(-1, 2, 2)
    # unique segments (a facet may be known to two ranks), endpoints in sorted order
    flip = (key[:, 0, 0] > key[:, 1, 0]) | ((key[:, 0, 0] == key[:, 1, 0])
                                           & (key[:, 0, 1] > key[:, 1, 1]))
    key[flip] = key[flip][:, ::-1]
    segs[flip] = segs[flip][:, ::-1]
    _, first = np.unique(key.reshape(-1, 4), axis=0, return_index=True)
    segs, key = segs[first], key[first]
    vertices, index = np.unique(key.reshape(-1, 2), axis=0, return_inverse=True)
    index = index.reshape(-1, 2)
    # turning angle at each vertex from its (two) facets
    far: dict[int, list[np.ndarray]] = {}
    for f, (a, b) in enumerate(index):
        far.setdefault(a, []).append(segs[f, 1] - segs[f, 0])
        far.setdefault(b, []).append(segs[f, 0] - segs[f, 1])
    turn = np.zeros(len(vertices))
    for v, d in far.items():
        if len(d) == 2:
            c = d[0] @ d[1] / (np.linalg.norm(d[0]) * np.linalg.norm(d[1]))
            turn[v] = np.pi - np.arccos(np.clip(c, -1.0, 1.0))
    turn[turn > np.pi / 6] = 0.0
    length = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    tol = 1.5 * length * turn[index].max(axis=1) / 8.0
    return segs, np.maximum(tol, 1e-10 * size)


def curve_vertices(mesh: dolfinx.mesh.Mesh, geometry, name: str) -> np.ndarray:
    """The mesh vertices on a named curve or edge, in order along it (n, 2); collective.

    A closed curve starts and ends at the same vertex. Raises ValueError for an unknown name
    or a curve that branches.
    """
    tags = {**geometry.curves, **geometry.edges}
    if name not in tags:
        raise ValueError(f"unknown curve {name!r}; the geometry's curves and edges are: "
                         f"{known_names('curves or edges', tags)}")
    local = facet_segments(mesh, _tagged_facets(geometry, tags[name]))
    segs = np.concatenate(mesh.comm.allgather(local)).reshape(-1, 2, 2)
    if len(segs) == 0:
        raise ValueError(f"curve {name!r} has no facets in the mesh")
    key = np.round(segs / (1e-9 * extent(mesh)[1])).astype(np.int64)
    vertices, index = np.unique(key.reshape(-1, 2), axis=0, return_inverse=True)
    coords = np.zeros((len(vertices), 2))
    coords[index] = segs.reshape(-1, 2)
    links: dict[int, list[int]] = {}
    for a, b in {tuple(sorted(e)) for e in index.reshape(-1, 2).tolist()}:
        links.setdefault(a, []).append(b)
        links.setdefault(b, []).append(a)
    if any(len(v) > 2 for v in links.values()):
        raise ValueError(f"curve {name!r} branches (a vertex with more than two facets); "
                         "ask for its parts separately")
    return coords[_walk(links)]


def _walk(links: dict[int, list[int]]) -> list[int]:
    """The vertices of a chain (or a loop, closed by its first vertex) in order."""
    ends = [v for v, n in links.items() if len(n) == 1]
    start = min(ends) if ends else min(links)
    path, previous = [start], None
    while True:
        nxt = [v for v in links[path[-1]] if v != previous]
        if not nxt or (not ends and nxt[0] == start and len(path) > 2):
            break
        previous = path[-1]
        path.append(nxt[0])
    if not ends:
        path.append(start)
    return path


# --- point sources near the boundary ---------------------------------------------------------
def _on_curved_boundary(mesh: dolfinx.mesh.Mesh, facet_tags, points: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Which points lie on a (curved) exterior facet of a cell owned here, and its tag.

    The point is pulled back to the reference triangle of each owned cell whose bounding box
    holds it (a point on a curved facet may lie outside the hull of the cell's nodes, which
    the collision test uses); it is on the cell's local facet j (opposite vertex j) if its
    barycentric coordinates are >= -tol and the j-th is <= tol, tol = 1e-9 x plate size /
    cell size. Collective.
    """
    tdim = mesh.topology.dim
    fdim = tdim - 1
    mesh.topology.create_connectivity(tdim, fdim)
    mesh.topology.create_connectivity(fdim, tdim)
    cell_facets = mesh.topology.connectivity(tdim, fdim)
    tag_of = _facet_tag_of(mesh, facet_tags)
    exterior = np.zeros(len(tag_of), dtype=bool)
    exterior[dolfinx.mesh.exterior_facet_indices(mesh.topology)] = True
    size = extent(mesh)[1]
    dofmap = compat.geometry_dofmap(mesh)
    gdim = mesh.geometry.dim
    pts = np.zeros((len(points), 3))
    pts[:, :2] = points
    on, tag = np.zeros(len(points), dtype=bool), np.full(len(points), -1, dtype=np.int64)
    for i, cells in enumerate(owned_cells_near(mesh, pts)):
        for c in cells:
            x = mesh.geometry.x[dofmap[c], :gdim]
            X = compat.pull_back(mesh, pts[i : i + 1, :gdim], x)[0]
            bary = np.array([1.0 - X[0] - X[1], X[0], X[1]])
            tol = 1e-9 * size / np.max(np.linalg.norm(x[:3, None] - x[None, :3], axis=2))
            if np.min(bary) < -tol:
                continue
            for j, f in enumerate(cell_facets.links(c)):
                if exterior[f] and bary[j] <= tol:
                    on[i], tag[i] = True, tag_of[f]
    return on, tag


def _boundary_distances(mesh: dolfinx.mesh.Mesh, facet_tags, points: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each point to the boundary (global) and the tag of the nearest boundary
    facet (-1: none). Collective."""
    segments, facets = boundary_segments(mesh, gather=False)
    tags = _facet_tag_of(mesh, facet_tags)[facets]
    local = np.full(len(points), np.inf)
    nearest = np.full(len(points), -1, dtype=np.int64)
    if len(segments):
        dist = point_segment_distances(points, segments)
        local, nearest = dist.min(axis=1), tags[dist.argmin(axis=1)]
    if compat.coordinate_degree(mesh) > 1:  # curved facets: their chords are not enough
        on, tag = _on_curved_boundary(mesh, facet_tags, points)
        local, nearest = np.where(on, 0.0, local), np.where(on, tag, nearest)
    gathered = mesh.comm.allgather((local, nearest))
    distance = np.min([g[0] for g in gathered], axis=0)
    owner = np.argmin([g[0] for g in gathered], axis=0)
    return distance, np.array([gathered[r][1][i] for i, r in enumerate(owner)])


def check_point_terms(plate) -> None:
    """Refuse point sources on the boundary, or within round-off of it (issue 10).

    Phi = 0 is imposed strongly on the whole boundary: a Dirac term on a boundary node lands on
    a Dirichlet row and is overwritten, so the source silently vanishes (a flat, stress free
    plate). Tolerance: 1e-9 x the plate's size from any boundary facet. Collective.
    """
    terms = [(d, t) for d in plate.defects for t in d.point_terms(plate)]
    if not global_max(plate.comm, len(terms)):
        return
    points = np.array([t.point[:2] for _, t in terms])
    distance, edge_tag = _boundary_distances(plate.mesh, plate.geometry.facet_tags, points)
    tol = 1e-9 * extent(plate.mesh)[1]
    names = {tag: name for name, tag in plate.geometry.edges.items()}
    for (defect, term), d, tag in zip(terms, distance, edge_tag):
        if d > tol:
            continue
        where = f"on edge {names[tag]!r}" if tag in names else "on the boundary"
        site = getattr(defect, "site", None)
        xy = f"({term.point[0]:.6g}, {term.point[1]:.6g})"
        site = f"site {site!r} = {xy}" if isinstance(site, str) else f"site {xy}"
        raise ValueError(
            f"{type(defect).__name__} at {site} "
            f"lies {where} (distance {d:.1e}, tolerance {tol:.1e} = 1e-9 x the plate "
            f"size): a point source {_ON_FIELD[term.field]} there is refused, since the "
            "Airy function is pinned on the boundary (Phi = 0 on its Dirichlet rows, and w "
            "= 0 on supported edges): the source would be overwritten and the plate would "
            "come out flat and stress free. Move the site inside the plate.")


# --- Dirichlet conditions and rigid modes ----------------------------------------------------
def boundary_conditions(plate, pins: Sequence) -> tuple[list, int]:
    """The plate's Dirichlet conditions and its number of free Phi dofs (collective).

    Phi = ``plate.airy_boundary`` (0 unless a membrane load is applied) on the outer boundary
    (``d_n Phi`` is weak, in the forms), w = 0 on clamped
    and simply supported edges and at the pins (mesh nodes); with holes
    (:mod:`fvk_dolfinx.holes`) also w = 0 off the sheet, and Phi's followers are not free. Raises
    ValueError for a pin off the mesh's nodes or constraints that leave a rigid mode of w.
    """
    msh, W = plate.mesh, plate.W
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, fdim + 1)
    exterior = dolfinx.mesh.exterior_facet_indices(msh.topology)
    (V0, _), (V1, _) = plate.V
    airy_dofs = fem.locate_dofs_topological((W.sub(1), V1), fdim, exterior)
    # Phi's values: plate.airy_boundary (zero, or an applied membrane load's, fvk_dolfinx.loads)
    bcs = [fem.dirichletbc(plate.airy_boundary, airy_dofs, W.sub(1))]
    held = []  # the collapsed w dofs each condition on w fixes (for the rigid-mode check)

    supported = edge_facets(plate.geometry, plate.edge_kinds, ("clamped", "simply_supported"))
    if global_sum(plate.comm, len(supported)) > 0:
        dofs = fem.locate_dofs_topological((W.sub(0), V0), fdim, supported)
        bcs.append(fem.dirichletbc(fem.Function(V0), dofs, W.sub(0)))
        held.append(dofs[1])

    for p in pins:
        dofs = _pin_dofs(plate, p)
        bcs.append(fem.dirichletbc(fem.Function(V0), dofs, W.sub(0)))
        held.append(dofs[1])

    if plate.foundation is None:  # a foundation holds the rigid modes (fvk_dolfinx.foundation)
        _check_rigid_modes(plate, held, pins)
    if plate.holes is not None:  # --- holes hook: w = 0 off the sheet (no rigid-mode hold)
        bcs.append(plate.holes.deflection_bc(plate))

    # Free Phi dofs: the Phi block of the Hessian is negative definite on them (docs/theory.md,
    # "Solving and stability").
    imap = V1.dofmap.index_map
    n_fixed = int(global_sum(plate.comm, np.count_nonzero(airy_dofs[1] < imap.size_local)))
    if plate.holes is not None:  # --- holes hook: follower Phi dofs are not free
        n_fixed += plate.holes.n_constrained
    return bcs, imap.size_global - n_fixed


def _pin_dofs(plate, pin):
    """The (W, V0) dofs of w at a pin; ValueError if it is no node of the mesh."""
    V0 = plate.V[0][0]
    xy = plate.site(pin)
    dofs = fem.locate_dofs_geometrical(
        (plate.W.sub(0), V0), lambda x: np.isclose(x[0], xy[0]) & np.isclose(x[1], xy[1]))
    owned = np.count_nonzero(dofs[1] < V0.dofmap.index_map.size_local)
    if global_sum(plate.comm, owned) == 0:
        raise ValueError(f"pin {pin!r} at {tuple(xy[:2])} is not a node of the mesh; pins "
                         "must sit on mesh vertices (use a geometry point)")
    return dofs


def _check_rigid_modes(plate, held: list[np.ndarray], pins) -> None:
    """Refuse constraints of w that leave a rigid mode ``a + b x + c y`` free (issue 10).

    The rows are every constraint w's Dirichlet conditions put on span{1, x, y}: its value
    ``(1, x, y)`` at each constrained w dof (supported and clamped edges, pins) and, on clamped
    facets, its normal slope ``(0, n_x, n_y)`` (the Nitsche ``d_n w = 0``). Their Gram matrix
    is summed over all ranks; a null vector is a free mode.
    """
    centre, size = extent(plate.mesh)
    V0 = plate.V[0][0]
    n_owned = V0.dofmap.index_map.size_local
    coords = V0.tabulate_dof_coordinates()[:, :2]
    rows = []
    for dofs in held:
        xy = (coords[dofs[dofs < n_owned]] - centre) / size
        rows.append(np.column_stack((np.ones(len(xy)), xy)))
    clamped = edge_facets(plate.geometry, plate.edge_kinds, ("clamped",))
    for a, b in facet_segments(plate.mesh, clamped):
        t = b - a
        rows.append(np.array([[0.0, -t[1], t[0]]]) / np.linalg.norm(t))
    rows = np.vstack(rows) if rows else np.zeros((0, 3))
    gram = global_sum(plate.comm, rows.T @ rows)
    eigenvalues, vectors = np.linalg.eigh(gram)
    free = vectors[:, eigenvalues <= 1e-12 * max(np.trace(gram), 1e-300)]
    if free.shape[1] == 0:
        return
    kinds = {n: k for n, k in plate.edge_kinds.items() if k != "free"}
    held = ", ".join([f"{k.replace('_', ' ')} edge {n!r}" for n, k in kinds.items()]
                     + ([f"pins {list(pins)!r}"] if len(pins) else [])) or "nothing"
    raise ValueError(
        f"w's constraints ({held}) leave rigid modes of w free: {_free_modes(plate, free)}; "
        "Newton would converge to an arbitrary rigid motion. Pin at least three "
        "non-collinear points in all (e.g. three corners; pins on a supported edge count), "
        "or clamp an edge")


def _free_modes(plate, free: np.ndarray) -> str:
    """Words for the null space of the rigid-mode Gram matrix (columns a + b x' + c y')."""
    if free.shape[1] == 3:
        return "w is constrained nowhere (translation and the tilts about x and y)"
    centre, size = extent(plate.mesh)
    if free.shape[1] == 2:
        # Only one point is held: it is where every free mode vanishes.
        a = free.T
        point = centre + size * np.linalg.lstsq(a[:, 1:], -a[:, 0], rcond=None)[0]
        return (f"w is held at one point, ({point[0]:.6g}, {point[1]:.6g}), only: the tilts "
                "about two axes through it")
    a, b, c = free[:, 0]
    normal = np.array([b, c]) / np.hypot(b, c)
    point = centre - size * a / np.hypot(b, c) * normal
    direction = np.array([-normal[1], normal[0]])
    direction *= np.sign(direction[np.argmax(np.abs(direction))])
    point, direction = (np.where(np.abs(v) < 1e-12 * s, 0.0, v) + 0.0
                        for v, s in ((point, size), (direction, 1.0)))
    edges = _edges_on_line(plate, point, normal, size)
    on = f" (the {', '.join(edges)} edge{'s' if len(edges) > 1 else ''})" if edges else ""
    return (f"the rotation about the line through ({point[0]:.6g}, {point[1]:.6g}) along "
            f"({direction[0]:.6g}, {direction[1]:.6g}){on}, on which every constraint lies")


def _edges_on_line(plate, point, normal, size) -> list[str]:
    """Names of the geometry's edges that lie on the line (point, normal); collective."""
    out = []
    for name, tag in plate.geometry.edges.items():
        segments = facet_segments(plate.mesh, _tagged_facets(plate.geometry, tag))
        gaps = [abs((x - point) @ normal) for seg in segments for x in seg]
        far = global_max(plate.comm, max(gaps, default=0.0))
        count = global_sum(plate.comm, len(gaps))
        if count and far <= 1e-9 * size:
            out.append(name)
    return out
