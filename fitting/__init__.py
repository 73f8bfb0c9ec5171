"""fitting — inverse rendering with diffrast: free leaves, losses, solvers, uncertainty.

    import optimistix as optx
    free = [ft.Free(lambda s: s.model, ft.Rigid),                 # pose on SE(3)
            ft.Free(lambda s: s.lights[1].position)]              # a light position
    result = ft.fit(scene, [ft.Target(photo, mask)], free,
                    optx.LevenbergMarquardt(rtol=1e-6, atol=1e-8))
    result.scene, result.estimates, result.converged               # fitted scene, ± errors

The data flow, one module per idea: `params` (`Free` selections of a scene ↔ one flat `y`;
each leaf with its reparameterisation from `reparam`, poses on SE(3) via `lie`, optionally
a Gaussian `Prior`) →
`objective` (`Target`s, `LossConfig`, `residual_fn(y, objective)`, with `losses`: masks,
pyramid, robust) → `solvers` (optimistix solvers by name, for the command line) → `driver`
(the step loop: progress, keep-best, stopping, multi-start) → `fitter` (`fit`,
`fit_objective`, `FitResult`) → `uncertainty` (standard errors from JᵀJ). `starts` spreads
a multi-start's rotations evenly over SO(3), `rounds` plans its rounds;
`synthetic` makes perturbations, pose errors
and noise for experiments. `photoset` (`PhotoSet`, `fit_lights`)
fits one light per photo of a fixed scene (photometric-stereo calibration) with `block_lm`,
Levenberg–Marquardt through the Schur complement for shared + per-item parameters. Files, terminals and reports live in
the application layer `fitting.app` (the `diffrast` command), which this package never
imports; this package uses only diffrast's public API.
"""

from . import lie as lie
from . import losses as losses
from . import solvers as solvers
from . import starts as starts
from . import synthetic as synthetic
from ._warnings import FitWarning as FitWarning
from ._warnings import IdentifiabilityWarning as IdentifiabilityWarning
from ._warnings import NoiseModelWarning as NoiseModelWarning
from ._warnings import StartValueWarning as StartValueWarning
from .fitter import Estimate as Estimate
from .fitter import Finalist as Finalist
from .fitter import FitResult as FitResult
from .fitter import as_solver as as_solver
from .fitter import evaluate as evaluate
from .fitter import fit as fit
from .fitter import fit_objective as fit_objective
from .fitter import render_views as render_views
from .fitter import synthesize as synthesize
from .objective import Aux as Aux
from .objective import LossConfig as LossConfig
from .objective import Objective as Objective
from .objective import Target as Target
from .objective import residual_fn as residual_fn
from .objective import scalar_fn as scalar_fn
from .objective import trace_count as trace_count
from .params import Free as Free
from .photoset import LightSetFit as LightSetFit
from .photoset import PhotoSet as PhotoSet
from .photoset import fit_lights as fit_lights
from .photoset import lambertian_lights as lambertian_lights
from .block_lm import BlockLMResult as BlockLMResult
from .block_lm import block_lm as block_lm
from .params import Params as Params
from .params import Prior as Prior
from .reparam import Additive as Additive
from .reparam import Logit as Logit
from .reparam import LogScale as LogScale
from .reparam import Rigid as Rigid
from .reparam import UnitDirection as UnitDirection
from .solvers import SOLVERS as SOLVERS
from .solvers import make_solver as make_solver
from .uncertainty import Uncertainty as Uncertainty
from .uncertainty import standard_errors as standard_errors

__all__ = [
    "Additive", "as_solver", "Aux", "block_lm", "BlockLMResult", "Estimate", "evaluate", "Finalist", "fit", "fit_objective",
    "FitResult", "fit_lights", "Free", "lambertian_lights", "lie", "LightSetFit", "Logit", "LogScale", "LossConfig", "losses", "make_solver",
    "Objective", "Params", "PhotoSet", "Prior", "render_views", "residual_fn", "Rigid", "scalar_fn", "SOLVERS",
    "solvers", "standard_errors", "starts", "synthesize", "synthetic", "Target", "trace_count",
    "Uncertainty", "UnitDirection",
]
__all__ += ["FitWarning", "IdentifiabilityWarning", "NoiseModelWarning", "StartValueWarning"]
