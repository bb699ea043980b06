"""The ``priorlib_onesided`` Mitsuba integrator (see :mod:`pipeline.render.mitsuba_backend`).

Imported only after a Mitsuba variant is set. ``@dr.syntax`` recompiles ``sample`` in this
module's globals, hence the top-level ``mi`` / ``dr`` imports.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

_REGISTERED: set[str] = set()


def register() -> None:
    """Register ``priorlib_onesided`` for the current variant (once per variant)."""
    if mi.variant() in _REGISTERED:
        return

    class OneSidedIntegrator(mi.SamplingIntegrator):
        """First front-face hit (passing through back faces): colour, alpha, ray distance."""

        def __init__(self, props):
            super().__init__(props)
            self.max_passes = int(props.get("max_passes", 32))
            self.headlight = bool(props.get("headlight", False))
            self.ambient = float(props.get("ambient", 0.3))

        def aov_names(self):
            return ["dist"]

        @dr.syntax
        def sample(self, scene, sampler, ray, medium=None, active=True):
            ray = mi.Ray3f(ray)
            o = mi.Point3f(ray.o)
            active = mi.Bool(active)
            si = scene.ray_intersect(ray, active)
            back = active & si.is_valid() & (dr.dot(si.n, ray.d) > 0)
            i = mi.UInt32(0)
            while back & (i < self.max_passes - 1):
                ray = si.spawn_ray(ray.d)
                si = scene.ray_intersect(ray, back)
                back &= si.is_valid() & (dr.dot(si.n, ray.d) > 0)
                i += 1
            hit = active & si.is_valid() & (dr.dot(si.n, ray.d) <= 0)
            bsdf = si.bsdf(ray)
            albedo = bsdf.eval_diffuse_reflectance(si, hit)
            L = mi.Color3f(0.0)
            if self.headlight:
                L = albedo * self.ambient
                ctx = mi.BSDFContext()
                ds, w = scene.sample_emitter_direction(si, sampler.next_2d(hit), False, hit)
                f = bsdf.eval(ctx, si, si.to_local(ds.d), hit)
                L += dr.select(hit & (ds.pdf > 0), w * f, 0.0)
            else:
                L = albedo
            L = dr.select(hit, L, 0.0)
            dist = dr.select(hit, dr.norm(si.p - o), 0.0)
            return L, hit, [dist]

    mi.register_integrator("priorlib_onesided", lambda props: OneSidedIntegrator(props))
    _REGISTERED.add(mi.variant())
