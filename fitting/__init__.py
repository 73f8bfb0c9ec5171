"""fitting — inverse rendering with diffrast: parameters, losses, solvers, uncertainty.

    base = SceneBase.from_spec(spec)                       # values of a scene file
    space = ParamSpace.create(base, "pose,light,material") # what is free → flat y
    objective = Objective.create(space, [target_rgba])     # residuals r(y)
    result = fit(objective, solver="lm", steps=40)         # optimistix, step by step
    result.values(), result.stderr()                        # user units ± standard errors

Modules (one idea each): `lie` (SO(3)/SE(3) exp/log), `reparam` (unconstrained ↔ user
values), `views` (look-at cameras), `base` (`SceneBase`), `names` (free-parameter names),
`space` (`ParamSpace`: y ↔ scenes), `losses` (residuals, pyramid, robust), `objective`
(`Objective`, `residual_fn`), `solvers` (by name), `driver` (the step loop, multi-start),
`uncertainty` (standard errors), `fitter` (`fit`, `FitResult`), `spec_out` (fitted values →
scene file), `images` (comparison and loss-curve images), `outputs` (an output folder),
`synthetic` (perturbations, pose errors, noise), `command` (the `diffrast fit` /
`diffrast demo` commands), `demo`.
"""

from . import lie as lie
from . import losses as losses
from . import outputs as outputs
from . import synthetic as synthetic
from .base import SceneBase as SceneBase
from .base import decompose_model as decompose_model
from .base import settings_from_spec as settings_from_spec
from .driver import RunResult as RunResult
from .driver import final_jacobian as final_jacobian
from .driver import run as run
from .driver import run_batch as run_batch
from .fitter import FitResult as FitResult
from .fitter import evaluate as evaluate
from .fitter import fit as fit
from .fitter import render_views as render_views
from .fitter import synthesize as synthesize
from .objective import Aux as Aux
from .objective import LossConfig as LossConfig
from .objective import Objective as Objective
from .objective import Target as Target
from .objective import residual_fn as residual_fn
from .objective import scalar_fn as scalar_fn
from .objective import trace_count as trace_count
from .reparam import Additive as Additive
from .reparam import Logit as Logit
from .reparam import LogScale as LogScale
from .reparam import Rigid as Rigid
from .reparam import UnitDirection as UnitDirection
from .solvers import SOLVERS as SOLVERS
from .solvers import make_solver as make_solver
from .space import ParamSpace as ParamSpace
from .uncertainty import Uncertainty as Uncertainty
from .uncertainty import standard_errors as standard_errors
from .views import View as View

__all__ = [
    "Additive", "Aux", "decompose_model", "evaluate", "final_jacobian", "fit", "FitResult",
    "lie", "Logit", "LogScale", "LossConfig", "losses", "make_solver", "Objective", "outputs",
    "ParamSpace", "render_views", "residual_fn", "Rigid", "run", "run_batch", "RunResult",
    "scalar_fn", "SceneBase", "settings_from_spec", "SOLVERS", "standard_errors", "synthesize",
    "synthetic", "Target", "trace_count", "Uncertainty", "UnitDirection", "View",
]
