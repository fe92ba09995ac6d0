"""Small Monte Carlo helper shared by the wear experiments."""

import jax
import numpy as np

import wecjax
from wecjax import montecarlo as mc
from wecjax import spectra
from wecjax.fused import presets


def ensemble(params, hs, *, realizations=4, seed=0, model=None, duration=1500.0, t_start=500.0, levels=None, soft_width=None, tp=9.5, fused=False):
    """Monte Carlo statistics (wecjax.montecarlo.monte_carlo) of one machine and sea state;
    ``fused``: with the fused solver wecjax run uses for the model, else vmapped diffrax."""
    model = wecjax.Compressible() if model is None else model
    levels = np.arange(-2.0, 2.0001, 0.05) if levels is None else levels
    settings = mc.StreamSettings(duration=duration, t_start=t_start, soft_width=soft_width)
    keys = jax.random.split(jax.random.PRNGKey(seed), realizations)
    solver = None
    if fused:
        solver = presets.for_model("incompressible" if isinstance(model, wecjax.Incompressible) else "compressible", settings.rtol)
    sums = mc.ensemble_statistics(params, wecjax.SeaState(hs=hs, tp=tp), keys, levels, model=model, settings=settings, solver=solver)
    out = mc.monte_carlo(jax.device_get(sums), levels)
    out["psd_omega"] = np.asarray(spectra.psd_frequencies(settings.samples_per_chunk, settings.sample_dt))
    return out
