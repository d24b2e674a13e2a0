# SPDX-License-Identifier: Apache-2.0
"""
Independent physics truth: the static shape under gravity of a clamped scanned object (3-D FEM).

The object is the closed triangle mesh itself, meshed into tetrahedra by netgen (from an STL of
the given triangles, so tapered, notched and holed strips are meshed as they are), with H1 vector
elements of order ``FemSettings.order`` (2 by default, so a 2 mm strip does not lock in bending)
and a compressible Neo-Hookean energy (Lame parameters from E and nu) in the total-Lagrangian
form. Nothing here is shared with the planner's beam models (``pegflex_model``).

Solver: the mixed-integration-point Newton (Magisano, Leonetti, Garcea 2017; the strain at the
quadrature points iterates as an unknown of its own and equals the displacement's at
convergence, so the discrete problem is the plain displacement one), with its Hessian and
gradient evaluated in numpy at NGSolve's own quadrature points and factorised by NGSolve's
sparse Cholesky, kept while the updates are small. Written here: NGSolve has no such Newton,
and re-linearising its symbolic energy at every iteration was most of version 1's cost. A
table's states are solved in a walk through the grid from guesses extrapolated from the states
already solved. Where that Newton fails, Newton with an energy line search and load
continuation (version 1's solver, and all of it with ``FemSettings(reference=True)``) takes
over. The two agree to the tolerance: tip
deflection within 1e-5 relative and tip angle within 0.001 deg on the paper's strips and two
varying sections (``benchmarks/bench_fem_truth.py``).

Clamp: the jaws hold the top and bottom faces (outward normal within 45 deg of +-z in the object
frame) of the material within ``grasp_depth + grasp_offset`` of the grasped end. They are rigid
and do not slip: a stiff penalty ``0.5 k |u|^2`` (``k = FemSettings.penalty * E / maxh``) on those
faces, evaluated at the surface integration points, so the clamp line need not coincide with mesh
nodes and a grasp offset needs no new mesh; the mesh is refined to ``clamp_h`` along the clamp
lines of ``clamp_offsets``, as an element across the line blurs it by about its size. The end and
side faces are free, as between real jaws (the jaws press only on the top and bottom).

Frames: the solve runs in millimetres in the gripper frame at zero offset (origin on the clamp
line at the section's mid-height and mid-width, x along the undeformed object toward its tip);
gravity in the pitched gripper frame is ``g * (-sin p, 0, -cos p)``. The energy is proportional
to E at fixed nu, so the shape depends on ``load_factor * density * g / E`` only.

Centre line: station ``s`` is the cross-section of undeformed abscissa ``X = offset + s``; its
point is the mean deformed position of the material around it, a local linear least-squares fit
in X (a cos^2 weight of half-width two station spacings) over the element quadrature points, so
the fit is unbiased at the tip and follows a strip with a through-hole.

Discretisation (2 x 15 x 80 mm strip, E 3.6 MPa, nu 0.49, 1150 kg/m^3, grasp 6.8 mm, pitch 0,
clamp lines at 0.8 mm): tip deflection 27.33 mm at maxh 2 mm / order 2 (default, 15105 dofs),
27.70 mm at maxh 3 mm / order 3 (23463 dofs): the default is about 1.5 % too stiff. A textbook
cantilever (3 x 2 mm section) is matched within 1 % at maxh 2 mm / order 3.
"""

import dataclasses
import hashlib
import os
import tempfile
import time
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

#: Bump when the physics or the sampling changes, so cached tables are recomputed.
VERSION = 2
GRAVITY = 9.81  # [m/s^2]
GRASP_ENDS = ('min_x', 'max_x')
#: The fast Newton (:meth:`FemTruth._solve_fast`) keeps its factorisation after an update below
#: REUSE_BELOW times the length, refactorises when a kept one's update is not below
#: REFACTORISE_ABOVE times the last, and gives up after FAST_ITERATIONS (for the line-searched
#: Newton of version 1).
REUSE_BELOW, REFACTORISE_ABOVE, FAST_ITERATIONS = 1e-3, 0.5, 25


class _Diverged(Exception):
    """The fast Newton did not converge (the line-searched one is tried next)."""

    def __init__(self, iterations: int) -> None:
        super().__init__(f'no convergence in {iterations} iterations')
        self.iterations = iterations


@dataclasses.dataclass(frozen=True)
class FemSettings:
    """
    Discretisation and solver settings of the FEM truth.

    maxh : float, [m], largest tetrahedron edge handed to netgen
    order : int, polynomial order of the H1 vector elements
    penalty : float, clamp stiffness in units of E / maxh
    tol : float, Newton stops when the largest update is below ``tol`` times the length
    max_iterations : int, line-searched Newton iterations per load state
    ramp_step : float, largest load-factor step when ramping up from zero gravity (Newton's
        quadratic range for a thin strip is a tip rotation of about thickness / length; the
        fast path first tries one step)
    continuation_step : float, largest change of the load vector (in g) between table states
        (halved up to three times when Newton fails) where the line-searched Newton walks
    n_stations : int, stations of the centre line
    clamp_h : float, [m], element size along the clamp lines (a straddling element blurs the
        clamp line by about its size)
    clamp_offsets : tuple of float, [m], grasp offsets whose clamp lines are refined
    threads : int, NGSolve TaskManager threads (keep parallel callers from oversubscribing)
    reference : bool, solve as version 1 did (Newton with an energy line search and a new
        factorisation at every iteration, every offset ramped from zero gravity): slower, the
        same states within the tolerance; kept to measure the fast path against
    """

    maxh: float = 0.002
    order: int = 2
    penalty: float = 1e3
    tol: float = 1e-6
    max_iterations: int = 40
    ramp_step: float = 0.1
    continuation_step: float = 0.2
    n_stations: int = 41
    clamp_h: float = 0.0008
    clamp_offsets: Tuple[float, ...] = (-0.002, 0.0, 0.002)
    threads: int = 1
    reference: bool = False


def _write_stl(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    record = np.dtype([('n', '<f4', 3), ('v', '<f4', (3, 3)), ('attr', '<u2')])
    data = np.zeros(len(faces), record)
    data['n'], data['v'] = normal, tri
    with open(path, 'wb') as f:
        f.write(b'pegflex fem_truth'.ljust(80, b' '))
        f.write(np.uint32(len(faces)).tobytes())
        f.write(data.tobytes())


def _section_centre(vertices: np.ndarray, faces: np.ndarray, x: float) -> Tuple[float, float]:
    """Return the (y, z) mid-point of the bounding box of the mesh's section at ``x``."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    cross = (a[:, 0] - x) * (b[:, 0] - x) <= 0.0
    a, b = a[cross], b[cross]
    dx = b[:, 0] - a[:, 0]
    t = np.where(np.abs(dx) > 0, (x - a[:, 0]) / np.where(dx == 0, 1.0, dx), 0.5)
    points = a + t[:, None] * (b - a)
    if len(points) == 0:
        raise ValueError(f'the mesh has no section at x = {x} m')
    lo, hi = points.min(axis=0), points.max(axis=0)
    return 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])


class FemTruth:
    """
    Static large-deformation shape of a clamped closed mesh under gravity (netgen + NGSolve).

    vertices : (n, 3) float, [m], frame object (length along x, width y, thickness z)
    faces : (m, 3) int, a closed, consistently oriented triangle mesh
    density : [kg/m^3]
    youngs_modulus : [Pa]
    poisson_ratio : [-], below 0.5
    grasp_depth : [m], length held between the jaws from the grasped end
    grasp_end : 'min_x' or 'max_x', the end the jaws hold
    settings : FemSettings
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, density: float,
                 youngs_modulus: float, poisson_ratio: float, grasp_depth: float,
                 grasp_end: str = 'min_x', settings: FemSettings = FemSettings()) -> None:
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError('expected vertices (n, 3) and faces (m, 3)')
        if grasp_end not in GRASP_ENDS:
            raise ValueError(f'grasp_end must be one of {GRASP_ENDS}, got {grasp_end!r}')
        if not (density > 0 and youngs_modulus > 0 and -1.0 < poisson_ratio < 0.5):
            raise ValueError('expected density > 0, youngs_modulus > 0, -1 < poisson_ratio < 0.5')
        tri = vertices[faces]
        if np.einsum('ij,ij->i', tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() < 0:
            faces = faces[:, ::-1]  # inward winding: netgen needs the normals outward
        self.vertices, self.faces = vertices, faces
        self.density, self.youngs_modulus = float(density), float(youngs_modulus)
        self.poisson_ratio, self.grasp_depth = float(poisson_ratio), float(grasp_depth)
        self.grasp_end, self.settings = grasp_end, settings
        # Solve frame [m]: the tip toward +x (a half turn about z for 'max_x' keeps the winding).
        local = vertices * np.array([-1.0, -1.0, 1.0]) if grasp_end == 'max_x' else vertices
        local = local - np.array([local[:, 0].min() + self.grasp_depth, 0.0, 0.0])
        y_mid, z_mid = _section_centre(local, faces, 0.0)
        self._local = local - np.array([0.0, y_mid, z_mid])
        self.tip_x = float(self._local[:, 0].max())  # [m] free length at zero offset
        if self.tip_x <= 0:
            raise ValueError('grasp_depth is not shorter than the object')
        self._fem = None

    # -- cache key -----------------------------------------------------------------------------
    def key(self, extra: bytes = b'') -> str:
        """Return a hash of mesh, material, grasp, settings (not threads), VERSION, ``extra``."""
        h = hashlib.sha256()
        h.update(self.vertices.tobytes())
        h.update(self.faces.tobytes())
        h.update(repr((VERSION, self.density, self.youngs_modulus, self.poisson_ratio,
                       self.grasp_depth, self.grasp_end,
                       dataclasses.astuple(dataclasses.replace(self.settings, threads=1))
                       )).encode())  # the thread count does not change the result
        h.update(extra)
        return h.hexdigest()[:32]

    # -- FEM -----------------------------------------------------------------------------------
    def _setup(self) -> None:
        if self._fem is not None:
            return
        from netgen.meshing import MeshingParameters
        import ngsolve as ngs
        from netgen.stl import STLGeometry
        s = self.settings
        parameters = MeshingParameters(maxh=s.maxh * 1e3)  # netgen meshes in [mm]
        lo, hi = self._local.min(axis=0) * 1e3, self._local.max(axis=0) * 1e3
        for offset in s.clamp_offsets:
            x = offset * 1e3
            if lo[0] < x < hi[0]:
                for z in (lo[2], 0.5 * (lo[2] + hi[2]), hi[2]):
                    parameters.RestrictHLine((x, lo[1], z), (x, hi[1], z), s.clamp_h * 1e3)
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, 'object.stl')
            _write_stl(path, self._local * 1e3, self.faces)
            ngmesh = STLGeometry(path).GenerateMesh(parameters)
        mesh = ngs.Mesh(ngmesh)
        fes = ngs.VectorH1(mesh, order=s.order)
        u = fes.TrialFunction()
        E = self.youngs_modulus * 1e-6  # [N/mm^2]
        nu = self.poisson_ratio
        mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
        F = ngs.Id(3) + ngs.Grad(u)
        J = ngs.Det(F)
        psi = mu / 2 * (ngs.Trace(F.trans * F) - 3) - mu * ngs.log(J) + lam / 2 * ngs.log(J) ** 2
        gx, gz, clamp_x = ngs.Parameter(0.0), ngs.Parameter(0.0), ngs.Parameter(0.0)
        weight = self.density * GRAVITY * 1e-9  # [N/mm^3]
        normal = ngs.specialcf.normal(3)
        jaws = ngs.IfPos(clamp_x - ngs.x, 1.0, 0.0) * ngs.IfPos(normal[2] ** 2 - 0.5, 1.0, 0.0)
        k = s.penalty * E / (s.maxh * 1e3)
        a = ngs.BilinearForm(fes, symmetric=True)
        a += ngs.Variation(psi.Compile() * ngs.dx)
        a += ngs.Variation(-weight * (gx * u[0] + gz * u[2]) * ngs.dx)
        a += ngs.Variation(0.5 * k * jaws * (u * u) * ngs.ds(bonus_intorder=2 * s.order))
        # The fast path (:meth:`_linearise`) evaluates the strain energy itself, at the
        # quadrature points NGSolve integrates it with, into the sparsity of ``strain_part``;
        # the quadratic jaws' Hessian changes with the offset only (the zero volume term gives
        # it the same sparsity, so they add) and the load is linear.
        strain_part = ngs.BilinearForm(fes, symmetric=True)
        strain_part += ngs.Variation(psi.Compile() * ngs.dx)
        trial, test = fes.TnT()
        jaws_part = ngs.BilinearForm(fes, symmetric=True)
        jaws_part += k * jaws * (trial * test) * ngs.ds(bonus_intorder=2 * s.order)
        jaws_part += ngs.CoefficientFunction(0.0) * (trial * test) * ngs.dx
        loads = [ngs.LinearForm(weight * test[c] * ngs.dx) for c in (0, 2)]
        # quadrature points of the volume, for the centre-line fit
        ir = ngs.IntegrationRule(ngs.TET, 2 * s.order + 2)
        coords = np.array([v.point for v in mesh.vertices])
        tets = coords[np.array([[v.nr for v in el.vertices] for el in mesh.Elements(ngs.VOL)])]
        volume = np.abs(np.linalg.det(tets[:, 1:] - tets[:, :1])) / 6.0
        bary = np.array([[1.0 - sum(ip.point), *ip.point] for ip in ir])
        points = np.einsum('qv,evc->eqc', bary, tets).reshape(-1, 3)
        weights = (volume[:, None] * np.array([6.0 * ip.weight for ip in ir])).reshape(-1)
        gfu = ngs.GridFunction(fes)
        self._fem = {'ngs': ngs, 'mesh': mesh, 'fes': fes, 'a': a, 'gx': gx, 'gz': gz,
                     'clamp_x': clamp_x, 'gfu': gfu, 'points': points,
                     'res': gfu.vec.CreateVector(), 'du': gfu.vec.CreateVector(),
                     'weights': weights, 'ndof': fes.ndof, 'ne': mesh.ne,
                     'mpoints': mesh(points[:, 0], points[:, 1], points[:, 2]),
                     'strain_part': strain_part, 'jaws_part': jaws_part, 'loads': loads,
                     'lame': (mu, lam), 'jaws_offset': None, 'inverse': None,
                     'factorisations': 0, 'fits': {}, 'mip': None}

    def _solve(self, gvec: Tuple[float, float], offset: float,
               guess: Optional[np.ndarray] = None) -> Tuple[np.ndarray, int]:
        """Return the nodal solution vector and the Newton iterations for one load state."""
        if not self.settings.reference:
            self._setup()
            start = np.zeros(self._fem['ndof']) if guess is None else guess
            try:
                u, _, iterations = self._solve_fast(gvec, offset, start)
                return u, iterations
            except _Diverged:
                pass  # the line-searched Newton from the same guess
        return self._solve_reference(gvec, offset, guess)

    def _mip(self) -> dict:
        """
        Return the element data of the fast Newton (built on first use).

        The quadrature rule is the one NGSolve integrates the strain energy with (found by
        comparing energies), so the fast path solves the same discrete problem; per element
        the vector dofs, the basis gradients and weights at its points, and the positions of
        its 30 x 30 entries in the sparse matrix.
        """
        f = self._fem
        if f['mip'] is not None:
            return f['mip']
        ngs, mesh, fes = f['ngs'], f['mesh'], f['fes']
        x = f['gfu'].vec
        x.FV().NumPy()[:] = 1e-3 * np.sin(np.arange(fes.ndof))  # a strained state
        energy = f['strain_part'].Energy(x)
        F = ngs.Id(3) + ngs.Grad(f['gfu'])
        mu, lam = f['lame']
        psi = mu / 2 * (ngs.Trace(F.trans * F) - 3) - mu * ngs.log(ngs.Det(F)) \
            + lam / 2 * ngs.log(ngs.Det(F)) ** 2
        order = next((k for k in range(4 * self.settings.order + 1)
                      if abs(ngs.Integrate(psi, mesh, order=k) - energy) <= 1e-12 * abs(energy)),
                     None)
        if order is None:
            raise RuntimeError('the quadrature of the strain energy was not found')
        rule = ngs.IntegrationRule(ngs.TET, order)
        scalar = ngs.H1(mesh, order=self.settings.order)
        dofs, grads, weights = [], [], []
        for el in mesh.Elements(ngs.VOL):
            fe, trafo = scalar.GetFE(el), mesh.GetTrafo(el)
            dofs.append(scalar.GetDofNrs(el))
            for ip in rule:
                mapped = trafo(ip)
                grads.append(fe.CalcDShape(mapped))
                weights.append(ip.weight * mapped.measure)
        ne, nq = mesh.ne, len(rule)
        dofs = np.array(dofs, dtype=np.int64)
        vector = dofs[:, None, :] + scalar.ndof * np.arange(3)[None, :, None]  # (ne, 3, local)
        grads = np.array(grads).reshape(ne, nq, -1, 3)
        weights = np.array(weights).reshape(ne, nq)
        x.FV().NumPy()[:] = 0.0
        f['strain_part'].AssembleLinearization(x)  # the sparsity
        rows, cols, _ = f['strain_part'].mat.COO()
        key = np.asarray(rows, dtype=np.int64) * fes.ndof + np.asarray(cols, dtype=np.int64)
        flat = vector.reshape(ne, -1)
        entries = (flat[:, :, None] * fes.ndof + flat[:, None, :]).ravel()
        order_key = np.argsort(key)
        position = order_key[np.searchsorted(key[order_key], entries)]
        if not np.array_equal(key[position], entries):
            raise RuntimeError('an element entry is not in the sparsity')
        for load in f['loads']:
            load.Assemble()
        f['mip'] = {'vector': vector, 'grads': grads, 'wgrads': grads * weights[..., None, None],
                    'position': position, 'nnz': len(key),
                    'loads': [load.vec.FV().NumPy().copy() for load in f['loads']]}
        return f['mip']

    def _gradients(self, u: np.ndarray) -> np.ndarray:
        """Return the displacement gradient [-] at the fast path's quadrature points (n, 3, 3)."""
        m = self._mip()
        return np.einsum('eqid,eci->eqcd', m['grads'], u[m['vector']]).reshape(-1, 3, 3)

    def _strain(self, u: np.ndarray) -> np.ndarray:
        """Return the Green-Lagrange strain at the quadrature points (n, 3, 3)."""
        F = self._gradients(u) + np.eye(3)
        return 0.5 * (np.einsum('nki,nkj->nij', F, F) - np.eye(3))

    def _linearise(self, u: np.ndarray, strain: np.ndarray, gvec: Tuple[float, float],
                   matrix: bool = True) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return the mixed gradient, the strain of ``u`` and F; put the Hessian in the matrix.

        The stress and the material tangent are those of the independent strain ``strain``,
        the gradient adds the tangent times the gap to the strain of ``u`` (at ``strain`` =
        E(u) both are the energy's own), the Hessian's initial-stress part uses that stress;
        with ``matrix`` the Hessian plus the jaws' goes into ``strain_part.mat``.
        :raises FloatingPointError: a strain with det C <= 0.
        """
        f, m = self._fem, self._mip()
        mu, lam = f['lame']
        eye = np.eye(3)
        ne, nq = m['grads'].shape[:2]
        F = self._gradients(u) + eye
        own = 0.5 * (np.einsum('nki,nkj->nij', F, F) - eye)
        C = 2.0 * strain + eye
        det = np.linalg.det(C)
        if not np.all(det > 0):
            raise FloatingPointError('a strain with det C <= 0')
        Ci = np.linalg.inv(C)
        log_j = 0.5 * np.log(det)
        beta = (mu - lam * log_j)[:, None, None]
        S = mu * (eye - Ci) + (lam * log_j)[:, None, None] * Ci  # second Piola-Kirchhoff
        gap = own - strain
        mixed = S + (lam * np.einsum('nij,nij->n', Ci, gap))[:, None, None] * Ci \
            + 2.0 * beta * (Ci @ gap @ Ci)
        first = (F @ mixed).reshape(ne, nq, 3, 3)
        local = np.einsum('eqcd,eqid->eci', first, m['wgrads'])
        gradient = np.bincount(m['vector'].ravel(), weights=local.ravel(), minlength=f['ndof'])
        gradient -= gvec[0] * m['loads'][0] + gvec[1] * m['loads'][1]
        if matrix:
            # The Hessian's element blocks [c, i, a, j] (component, basis function): with
            # A = F C^-1 the material part is lam (wg A)_ic (g A)_ja + beta (wg A)_ia (g A)_jc
            # + beta (F C^-1 F^T)_ca (wg C^-1 g^T)_ij, the initial-stress part
            # delta_ca (wg S g^T)_ij (g the basis gradients, wg times the weights).
            A = (F @ Ci).reshape(ne, nq, 3, 3)
            B = (A.reshape(-1, 3, 3) @ np.transpose(F, (0, 2, 1))).reshape(ne, nq, 3, 3)
            beta = beta.reshape(ne, nq, 1, 1)
            At = np.swapaxes(A, 2, 3)
            left = m['wgrads'] @ At  # (e, q, i, c)
            right = m['grads'] @ At  # (e, q, j, a)
            gt = np.swapaxes(m['grads'], 2, 3)
            inner = m['wgrads'] @ (beta * Ci.reshape(ne, nq, 3, 3)) @ gt  # (e, q, i, j)
            stress = (m['wgrads'] @ S.reshape(ne, nq, 3, 3) @ gt).sum(axis=1)
            block = np.einsum('eqic,eqja->eciaj', lam * left, right, optimize=True) \
                + np.einsum('eqia,eqjc->eciaj', left, beta * right, optimize=True) \
                + np.einsum('eqca,eqij->eciaj', B, inner, optimize=True)
            block += np.einsum('ca,eij->eciaj', eye, stress)
            values = np.bincount(m['position'], weights=block.ravel(), minlength=m['nnz'])
            f['strain_part'].mat.AsVector().FV().NumPy()[:] = \
                values + f['jaws_part'].mat.AsVector().FV().NumPy()
        return gradient, own, F

    def _factorise(self) -> None:
        """Factorise the fast path's matrix (in place when there is a factorisation)."""
        f = self._fem
        f['factorisations'] += 1
        if f['inverse'] is not None:
            try:
                f['inverse'].Update()
                return
            except Exception:  # noqa: B902 (an indefinite Hessian: a new factorisation)
                pass
        mat, free = f['strain_part'].mat, f['fes'].FreeDofs()
        try:
            f['inverse'] = mat.Inverse(free, inverse='sparsecholesky')
        except Exception:  # noqa: B902 (an indefinite Hessian far from equilibrium)
            f['inverse'] = mat.Inverse(free, inverse='umfpack')

    def _solve_fast(self, gvec: Tuple[float, float], offset: float, guess: np.ndarray,
                    strain: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray, int]:
        """
        Solve one load state by the mixed-integration-point Newton; return (u, E(u), its).

        The strain at the quadrature points is an unknown of its own while iterating (the
        stress of the step comes from it, and it is updated with the linearised strain), and
        equals the strain of the displacement at convergence, so the solution is the
        displacement formulation's (Magisano, Leonetti, Garcea, 2017). Where a displacement
        Newton step on a thin nearly incompressible strip turns a rotation into a spurious
        stretch, and the stress and tangent of that stretch make its next steps small, this
        one keeps the linearised strain: three or four iterations where the other takes ten.
        ``strain`` is the predicted strain (default the guess's own).
        :raises _Diverged: no convergence within FAST_ITERATIONS, or a diverging update.
        """
        self._setup()
        f = self._fem
        ngs = f['ngs']
        f['clamp_x'].Set(offset * 1e3)
        ngs.SetNumThreads(self.settings.threads)
        with ngs.TaskManager():
            if f['jaws_offset'] != offset:
                f['jaws_part'].Assemble()
                f['jaws_offset'] = offset
            x, res, du = f['gfu'].vec, f['res'], f['du']
            u = np.array(guess, dtype=np.float64)
            strain = self._strain(u) if strain is None else np.array(strain)
            scale = self.tip_x * 1e3 * self.settings.tol
            last, reuse = None, False
            for iterations in range(1, FAST_ITERATIONS + 1):
                x.FV().NumPy()[:] = u
                for fresh in (False, True) if reuse else (True,):
                    try:
                        gradient, own, F = self._linearise(u, strain, gvec, matrix=fresh)
                    except FloatingPointError:
                        raise _Diverged(iterations) from None
                    res.data = f['jaws_part'].mat * x
                    res.FV().NumPy()[:] += gradient
                    if fresh:
                        self._factorise()
                    du.data = f['inverse'] * res
                    step = du.FV().NumPy()
                    size = float(np.max(np.abs(step)))
                    if fresh or size < REFACTORISE_ABOVE * last:
                        break
                if not size < self.tip_x * 1e3:  # also NaN
                    raise _Diverged(iterations)
                G = self._gradients(step)
                FtG = np.transpose(F, (0, 2, 1)) @ G
                strain = own - 0.5 * (FtG + np.transpose(FtG, (0, 2, 1)))
                u -= step
                if size < scale:
                    return u, self._strain(u), iterations
                last, reuse = size, size < REUSE_BELOW * self.tip_x * 1e3
        raise _Diverged(FAST_ITERATIONS)

    def _solve_reference(self, gvec: Tuple[float, float], offset: float,
                         guess: Optional[np.ndarray] = None) -> Tuple[np.ndarray, int]:
        """Solve one load state by Newton with an energy line search, refactorising each time."""
        self._setup()
        f = self._fem
        ngs, a, gfu, fes = f['ngs'], f['a'], f['gfu'], f['fes']
        f['gx'].Set(gvec[0])
        f['gz'].Set(gvec[1])
        f['clamp_x'].Set(offset * 1e3)
        if guess is not None:
            gfu.vec.FV().NumPy()[:] = guess
        res, du = gfu.vec.CreateVector(), gfu.vec.CreateVector()
        trial = gfu.vec.CreateVector()
        scale = self.tip_x * 1e3 * self.settings.tol
        iterations = 0
        ngs.SetNumThreads(self.settings.threads)
        with ngs.TaskManager():
            for iterations in range(1, self.settings.max_iterations + 1):
                a.AssembleLinearization(gfu.vec)
                a.Apply(gfu.vec, res)
                try:
                    inverse = a.mat.Inverse(fes.FreeDofs(), inverse='sparsecholesky')
                except Exception:  # noqa: B902 (an indefinite Hessian far from equilibrium)
                    inverse = a.mat.Inverse(fes.FreeDofs(), inverse='umfpack')
                du.data = inverse * res
                # energy line search; near the solution the decrease is below round-off
                decrement = ngs.InnerProduct(du, res)
                energy, step = a.Energy(gfu.vec), 1.0
                slack = 1e-9 * abs(energy) + 1e-3 * abs(decrement)
                while step > 1.0 / 64:
                    trial.data = gfu.vec - step * du
                    if a.Energy(trial) <= energy + slack:
                        break
                    step /= 2
                gfu.vec.data = trial
                if step * np.max(np.abs(du.FV().NumPy())) < scale:
                    break
            else:
                raise RuntimeError(f'Newton did not converge at load {gvec}, offset {offset}')
        return gfu.vec.FV().NumPy().copy(), iterations

    def _fit(self, offset: float) -> tuple:
        """
        Return the stations, the map from quadrature points to the centre line and its parts.

        The local fit of a station is a weighted linear least-squares problem whose matrix
        does not depend on the solution, so its intercept is a fixed weighted sum of the
        points' deformed positions: row i of the sparse (N, points) map holds those weights.
        """
        f = self._fem
        if offset not in f['fits']:
            import scipy.sparse
            X = f['points'] * 1e-3
            free = self.tip_x - offset
            s = np.linspace(0.0, free, self.settings.n_stations)
            half = 2.0 * free / (self.settings.n_stations - 1)
            rows, cols, values = [], [], []
            for i, si in enumerate(s):
                d = X[:, 0] - (offset + si)
                w = f['weights'] * np.cos(0.5 * np.pi * np.clip(d / half, -1.0, 1.0)) ** 2
                m = np.flatnonzero(w > 0)
                wm, dm = w[m], d[m]
                normal = np.array([[wm.sum(), wm @ dm], [wm @ dm, wm @ dm ** 2]])
                intercept = np.linalg.solve(normal, np.array([1.0, 0.0]))  # row 0 of inverse
                rows.append(np.full(len(m), i))
                cols.append(m)
                values.append(wm * (intercept[0] + intercept[1] * dm))
            fit = scipy.sparse.csr_matrix(
                (np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))),
                shape=(len(s), len(X)))
            used = np.unique(np.concatenate(cols))
            fit = fit[:, used]
            rest = fit @ X[used][:, [0, 2]] - np.array([offset, 0.0])  # the undeformed part
            rest[:, 1] -= _section_centre(self._local, self.faces, offset)[1]
            f['fits'][offset] = (s, fit, used, rest)
        return f['fits'][offset]

    def _centre_line(self, solution: np.ndarray, offset: float) -> Tuple[np.ndarray, ...]:
        if self.settings.reference:
            return self._centre_line_reference(solution, offset)
        f = self._fem
        s, fit, used, rest = self._fit(offset)
        f['gfu'].vec.FV().NumPy()[:] = solution
        u = f['gfu'](f['mpoints'])[used] * 1e-3  # [m]
        out = rest + fit @ u[:, [0, 2]]
        return s, out[:, 0], out[:, 1]

    def _centre_line_reference(self, solution: np.ndarray,
                               offset: float) -> Tuple[np.ndarray, ...]:
        """Return the centre line as version 1 did, a least-squares fit per station."""
        f = self._fem
        f['gfu'].vec.FV().NumPy()[:] = solution
        u = f['gfu'](f['mpoints']) * 1e-3  # [m]
        X = f['points'] * 1e-3
        free = self.tip_x - offset
        s = np.linspace(0.0, free, self.settings.n_stations)
        half = 2.0 * free / (self.settings.n_stations - 1)
        y_mid, z_mid = _section_centre(self._local, self.faces, offset)
        out = np.empty((len(s), 2))
        for i, si in enumerate(s):
            d = X[:, 0] - (offset + si)
            w = f['weights'] * np.cos(0.5 * np.pi * np.clip(d / half, -1.0, 1.0)) ** 2
            m = w > 0
            A = np.stack([np.ones(m.sum()), d[m]], axis=1) * np.sqrt(w[m])[:, None]
            target = (X[m][:, [0, 2]] + u[m][:, [0, 2]]) * np.sqrt(w[m])[:, None]
            out[i] = np.linalg.lstsq(A, target, rcond=None)[0][0]
        return s, out[:, 0] - offset, out[:, 1] - z_mid

    # -- public API ----------------------------------------------------------------------------
    def shape(self, pitch: float, load_factor: float = 1.0,
              grasp_offset: float = 0.0) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return the deformed centre line in the gripper frame of the pitched clamp.

        pitch : [rad], > 0 raises the tip
        load_factor : multiplies gravity (the same as dividing E)
        grasp_offset : [m], > 0 holds the object deeper (shorter free part)

        Returned:
        s : (N,) float, [m], undeformed arc length from the clamp line to the tip
        x, z : (N,) float, [m], frame gripper (not rotated by the pitch; x = s at zero gravity)
        """
        sol = self._ramp(pitch, load_factor, grasp_offset)
        return self._centre_line(sol, grasp_offset)

    def _ramp(self, pitch: float, load_factor: float, offset: float,
              reference: bool = False) -> np.ndarray:
        """Solve one state by load stepping from zero gravity (the fast path tries one step)."""
        self._setup()
        prev, sol = None, np.zeros(self._fem['ndof'])
        solve = self._solve_reference if reference else self._solve
        if not (reference or self.settings.reference):
            try:
                return self._solve_fast(_gravity(pitch, load_factor), offset, sol)[0]
            except _Diverged:
                pass
        steps = max(2, int(np.ceil(abs(load_factor) / self.settings.ramp_step)))
        for lf in np.linspace(0.0, load_factor, steps + 1)[1:]:
            guess = sol if prev is None else 2.0 * sol - prev
            prev, (sol, _) = sol, solve(_gravity(pitch, lf), offset, guess)
        return sol

    def _continue(self, g: np.ndarray, offset: float, sol: np.ndarray, history: list,
                  reference: bool = False) -> Tuple[np.ndarray, int, list]:
        """Walk from the last state to load ``g`` in steps of at most ``continuation_step``."""
        solve = self._solve_reference if reference else self._solve
        start = history[-1][0] if history else g
        for attempt in range(4):
            limit = self.settings.continuation_step / 2 ** attempt
            steps = max(1, int(np.ceil(np.linalg.norm(g - start) / limit)))
            walk, current, total = list(history), sol, 0
            try:
                for t in np.linspace(0.0, 1.0, steps + 1)[1:]:
                    gt = start + t * (g - start)
                    current, it = solve(tuple(gt), offset, _predict(gt, walk, current))
                    walk, total = (walk + [(gt, current)])[-2:], total + it
                return current, total, walk
            except RuntimeError:
                if attempt == 3:
                    raise
        raise AssertionError('unreachable')

    def _walk_reference(self, p: np.ndarray, lf: np.ndarray, off: np.ndarray, store) -> int:
        """Solve the grid as version 1 did, ``store(k, i, j, solution)``; return iterations."""
        iterations = 0
        for k, o in enumerate(off):
            sol = self._ramp(p[0], lf[0], o)
            history = []  # (load vector, solution) of the last two states, for the predictor
            for i in range(len(p)):
                order = range(len(lf)) if i % 2 == 0 else range(len(lf) - 1, -1, -1)
                for j in order:
                    g = np.array(_gravity(p[i], lf[j]))
                    sol, it, history = self._continue(g, o, sol, history)
                    iterations += it
                    store(k, i, j, sol)
        return iterations

    def _walk_fast(self, p: np.ndarray, lf: np.ndarray, off: np.ndarray, store) -> int:
        """
        Solve the grid with predictions from the states already solved; return iterations.

        A serpentine through (pitch, load factor) at the first offset, backward at the next and
        so on, each starting from the state the last ended on. The guess of a state, its
        displacement and its strain at the quadrature points alike, extrapolates along its
        pitch's load factors (quadratically through the three nearest solved ones), corrected
        by the same extrapolation's error on the neighbouring pitch already solved (that
        pitch's state where there is none on its own); at a later offset it is the state at
        the offset before plus the same extrapolation of the difference of the two offsets.
        """
        iterations = 0
        walk = [(i, j) for i in range(len(p))
                for j in (range(len(lf)) if i % 2 == 0 else range(len(lf) - 1, -1, -1))]
        before: Dict[Tuple[int, int], tuple] = {}  # (u, strain) at the offset before
        last = None
        for k, o in enumerate(off):
            if k:
                walk = walk[::-1]
            here: Dict[Tuple[int, int], tuple] = {}
            for i, j in walk:
                g = _gravity(p[i], lf[j])
                weights = _extrapolation(here, i, j, lf)
                if k:
                    guess = tuple(before[(i, j)][n] + sum(
                        (w * (here[key][n] - before[key][n]) for key, w in weights.items()), 0.0)
                        for n in (0, 1))
                elif weights:
                    guess = tuple(sum(w * here[key][n] for key, w in weights.items())
                                  for n in (0, 1))
                else:
                    guess = None
                if guess is None:
                    u, it = self._ramp(p[i], lf[j], o), 0
                    state = (u, self._strain(u))
                else:
                    state, it = self._solve_guarded(g, o, guess, last, (p[i], lf[j]))
                here[(i, j)], last = state, (*state, g)
                iterations += it
                store(k, i, j, state[0])
            before = here
        return iterations

    def _solve_guarded(self, g: Tuple[float, float], offset: float, guess: tuple,
                       last: tuple, state: Tuple[float, float]) -> Tuple[tuple, int]:
        """
        Return ((u, strain), iterations) of load ``g`` solved from ``guess`` (u, strain).

        Else from ``last`` (u, strain, its load); else by version 1's continuation from it;
        else ramped from zero gravity at ``state`` (pitch, load factor) by version 1's Newton.
        """
        total = 0
        for start in (guess, last[:2]):
            try:
                u, strain, it = self._solve_fast(g, offset, *start)
                return (u, strain), total + it
            except _Diverged as error:
                total += error.iterations
        try:
            sol, it, _ = self._continue(np.array(g), offset, last[0],
                                        [(np.array(last[2]), last[0])], reference=True)
        except RuntimeError:
            sol, it = self._ramp(*state, offset, reference=True), 0
        return (sol, self._strain(sol)), total + it

    def tip_deflection(self, pitch: float = 0.0, load_factor: float = 1.0,
                       grasp_offset: float = 0.0) -> float:
        """Return the downward drop [m] of the tip in frame gripper (positive when it sags)."""
        return float(-self.shape(pitch, load_factor, grasp_offset)[2][-1])

    def tip_angle(self, pitch: float = 0.0, load_factor: float = 1.0,
                  grasp_offset: float = 0.0) -> float:
        """Return the angle [rad] of the centre line's last segment to gripper x (< 0 sagging)."""
        _, x, z = self.shape(pitch, load_factor, grasp_offset)
        return float(np.arctan2(z[-1] - z[-2], x[-1] - x[-2]))

    def table(self, pitches: Sequence[float], load_factors: Sequence[float],
              offsets: Sequence[float] = (0.0,), cache_dir: Optional[str] = None,
              verbose: bool = False) -> 'ShapeTable':
        """
        Return the ShapeTable of a grid, computed by continuation or read from the cache.

        pitches : (P,) float, [rad]; load_factors : (F,) float; offsets : (O,) float, [m]
        cache_dir : directory of the npz cache (default ~/.cache/pegflex/fem; '' disables it)
        verbose : print the cost
        """
        grid = [np.sort(np.asarray(g, dtype=np.float64)) for g in (pitches, load_factors, offsets)]
        if cache_dir is None:
            cache_dir = os.path.join(os.path.expanduser('~'), '.cache', 'pegflex', 'fem')
        path = None
        if cache_dir:
            key = self.key(b''.join(g.tobytes() for g in grid))
            path = os.path.join(cache_dir, f'{key}.npz')
            if os.path.exists(path):
                return ShapeTable.load(path)
        start = time.perf_counter()
        p, lf, off = grid
        n = self.settings.n_stations
        s = np.empty((len(off), n))
        x = np.empty((len(off), len(p), len(lf), n))
        z = np.empty_like(x)
        self._setup()
        factorisations = self._fem['factorisations']

        def store(k: int, i: int, j: int, solution: np.ndarray) -> None:
            s[k], x[k, i, j], z[k, i, j] = self._centre_line(solution, off[k])

        walk = self._walk_reference if self.settings.reference else self._walk_fast
        iterations = walk(p, lf, off, store)
        solves = len(p) * len(lf) * len(off)
        seconds = time.perf_counter() - start
        info = {'seconds': seconds, 'solves': solves, 'iterations': iterations,
                'factorisations': self._fem['factorisations'] - factorisations,
                'ndof': self._fem['ndof'], 'elements': self._fem['ne']}
        if verbose:
            print(f'fem_truth table: {solves} states, {iterations} Newton iterations, '
                  f'{info["ndof"]} dofs, {seconds:.1f} s')
        table = ShapeTable(p, lf, off, s, x, z, info)
        if path:
            os.makedirs(cache_dir, exist_ok=True)
            table.save(path)
        return table


def _gravity(pitch: float, load_factor: float) -> Tuple[float, float]:
    """Return the (x, z) gravity direction times load factor in the pitched gripper frame."""
    return (-load_factor * float(np.sin(pitch)), -load_factor * float(np.cos(pitch)))


def _lagrange(nodes: Sequence[float], at: float) -> np.ndarray:
    """Return the weights of the Lagrange polynomial through ``nodes`` evaluated ``at``."""
    nodes = np.asarray(nodes, dtype=np.float64)
    return np.array([np.prod([(at - b) / (a - b) for b in np.delete(nodes, n)])
                     for n, a in enumerate(nodes)])


def _extrapolation(known: dict, i: int, j: int, lf: np.ndarray) -> Dict[Tuple[int, int], float]:
    """
    Return the weights on the known (pitch, load factor) states of the guess at ``(i, j)``.

    Quadratic (linear, constant with fewer) along the load factors of pitch ``i`` through its
    nearest known states, plus the error of the same extrapolation at a complete neighbouring
    pitch; the neighbour's state at ``j`` when pitch ``i`` has none; empty when neither.
    """
    row = sorted((b for a, b in known if a == i), key=lambda b: abs(b - j))[:3]
    full = [a for a in (i - 1, i + 1) if all((a, b) in known for b in range(len(lf)))]
    if not row:
        return {(full[0], j): 1.0} if full else {}
    weights = {(i, b): w for b, w in zip(row, _lagrange(lf[row], lf[j]))}
    if full:
        weights[(full[0], j)] = 1.0
        for b in row:
            weights[(full[0], b)] = -weights[(i, b)]
    return weights


def _predict(g: np.ndarray, history: list, sol: np.ndarray) -> np.ndarray:
    """Return the secant extrapolation to load ``g`` from the last two (load, solution)."""
    if len(history) < 2:
        return sol
    (g0, s0), (g1, s1) = history
    d = g1 - g0
    t = float(np.dot(g - g1, d) / max(float(np.dot(d, d)), 1e-300))
    return s1 + np.clip(t, 0.0, 2.0) * (s1 - s0)


class ShapeTable:
    """
    Centre lines on a (offset, pitch, load factor) grid, interpolated linearly in each.

    pitches : (P,) float, [rad]; load_factors : (F,) float; offsets : (O,) float, [m]
    s : (O, N) float, [m]; x, z : (O, P, F, N) float, [m], frame gripper of the pitched clamp
    info : dict of the cost (seconds, solves, iterations, ndof, elements)
    """

    def __init__(self, pitches: np.ndarray, load_factors: np.ndarray, offsets: np.ndarray,
                 s: np.ndarray, x: np.ndarray, z: np.ndarray,
                 info: Optional[Dict[str, float]] = None) -> None:
        self.pitches, self.load_factors, self.offsets = pitches, load_factors, offsets
        self.s, self.x, self.z = s, x, z
        self.info = dict(info or {})

    def save(self, path: str) -> None:
        """Write the table to an npz file (atomically)."""
        tmp = f'{path}.{os.getpid()}.tmp.npz'
        np.savez(tmp, pitches=self.pitches, load_factors=self.load_factors,
                 offsets=self.offsets, s=self.s, x=self.x, z=self.z,
                 info_keys=np.array(list(self.info)),
                 info_values=np.array([float(v) for v in self.info.values()]))
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str) -> 'ShapeTable':
        """Read a table written by :meth:`save`."""
        with np.load(path) as d:
            info = dict(zip(d['info_keys'].tolist(), d['info_values'].tolist()))
            return cls(d['pitches'], d['load_factors'], d['offsets'], d['s'], d['x'], d['z'],
                       info)

    def shape(self, pitch: float, load_factor: float = 1.0,
              grasp_offset: float = 0.0) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (s, x, z), each (N,) [m], interpolated inside the grid (ValueError outside)."""
        (ko, wo), (kp, wp), (kf, wf) = (
            _bracket(self.offsets, grasp_offset, 'grasp_offset'),
            _bracket(self.pitches, pitch, 'pitch'),
            _bracket(self.load_factors, load_factor, 'load_factor'))
        s = (1 - wo) * self.s[ko[0]] + wo * self.s[ko[1]]
        out = []
        for a in (self.x, self.z):
            v = 0.0
            for io, co in zip(ko, (1 - wo, wo)):
                for ip, cp in zip(kp, (1 - wp, wp)):
                    for jf, cf in zip(kf, (1 - wf, wf)):
                        v = v + co * cp * cf * a[io, ip, jf]
            out.append(v)
        return s, out[0], out[1]


def _bracket(grid: np.ndarray, value: float, name: str) -> Tuple[Tuple[int, int], float]:
    """Return the two grid indices around ``value`` and the weight of the second."""
    tol = 1e-12 * max(1.0, float(np.max(np.abs(grid))))
    if value < grid[0] - tol or value > grid[-1] + tol:
        raise ValueError(f'{name} {value} is outside the table [{grid[0]}, {grid[-1]}]')
    if len(grid) == 1:
        return (0, 0), 0.0
    i = int(np.clip(np.searchsorted(grid, value) - 1, 0, len(grid) - 2))
    w = float(np.clip((value - grid[i]) / (grid[i + 1] - grid[i]), 0.0, 1.0))
    return (i, i + 1), w
