"""Normal contact force between two sets of bodies, from the plant's contact results."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class ContactForceMonitor(LeafSystem):
    """Total contact force between body set A (a tool) and body set B (what it works on).

    ```
                      ┌─────────────────────┐
    contact_results ─►│ ContactForceMonitor ├─► normal_force (1)  [N]
                      └─────────────────────┘─► force_W      (3)  [N], on A, world frame
    ```

    ``normal_force`` is the component of the total force on A along the force-weighted mean
    contact normal (hydroelastic: area-weighted face normals of each surface; point contact: the
    pair's normal), i.e. the paper's "normal contact force". Ground truth of the simulation, used
    for metrics and plots, not as a policy input (policies read the wrist F/T sensor).
    """

    def __init__(self, plant, bodies_a, bodies_b):
        super().__init__()
        self._a = {int(b.index()) for b in bodies_a}
        self._b = {int(b.index()) for b in bodies_b}
        self._geometry_to_body = {}
        for body in list(bodies_a) + list(bodies_b):
            for g in plant.GetCollisionGeometriesForBody(body):
                self._geometry_to_body[g] = int(body.index())
        self.contact_results_input = self.DeclareAbstractInputPort(
            "contact_results", plant.get_contact_results_output_port().Allocate())
        self.DeclareVectorOutputPort("normal_force", 1, self.CalcNormalForce)
        self.DeclareVectorOutputPort("force_W", 3, self.CalcForce)

    def _pairs(self, context):
        """(force on A in world, unit normal pointing into A) for each A-B contact."""
        results = self.contact_results_input.Eval(context)
        out = []
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            bm = self._geometry_to_body.get(surface.id_M())
            bn = self._geometry_to_body.get(surface.id_N())
            if bm is None or bn is None:
                continue
            # F_Ac_W is the force on body A of the info = the body of geometry M.
            if bm in self._a and bn in self._b:
                sign = 1.0
            elif bn in self._a and bm in self._b:
                sign = -1.0
            else:
                continue
            f_M = np.asarray(info.F_Ac_W().translational())
            normals = np.array([surface.face_normal(f) for f in range(surface.num_faces())])
            areas = np.array([surface.area(f) for f in range(surface.num_faces())])
            # Face normals point out of N into M.
            n_into_M = (areas[:, None] * normals).sum(axis=0)
            norm = np.linalg.norm(n_into_M)
            n_into_M = n_into_M / norm if norm > 0 else np.zeros(3)
            out.append((sign * f_M, sign * n_into_M))
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            ba, bb = int(info.bodyA_index()), int(info.bodyB_index())
            f_B = np.asarray(info.contact_force())  # on body B
            n_BA = np.asarray(info.point_pair().nhat_BA_W)  # from B into A
            if ba in self._a and bb in self._b:
                out.append((-f_B, n_BA))
            elif bb in self._a and ba in self._b:
                out.append((f_B, -n_BA))
        return out

    def CalcForce(self, context, output: BasicVector):
        total = np.zeros(3)
        for f, _ in self._pairs(context):
            total += f
        output.SetFromVector(total)

    def CalcNormalForce(self, context, output: BasicVector):
        pairs = self._pairs(context)
        total = sum((f @ n for f, n in pairs), 0.0)
        output.SetFromVector([max(0.0, float(total))])
