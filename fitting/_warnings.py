"""The warnings of a fit: Python `warnings` categories, one per kind of doubt about a result.

All derive from `FitWarning` (a `UserWarning`), so `warnings.simplefilter("error",
fitting.FitWarning)` turns every one into an exception and `"ignore"` silences them:

* `StartValueWarning` — a free value starts elsewhere than the scene has it
  (`fitting.Logit(clip=True)` moved entries at 0 or 1 inside the interval);
* `IdentifiabilityWarning` — the targets do not determine some free parameters separately
  (`JᵀJ` rank-deficient or nearly so; the message names them);
* `NoiseModelWarning` — the residuals are far from the independent pixel noise the standard
  errors assume, which then may be too small (the message says by about what factor).

`fitting.fit` issues the last two once per fit, from `fitting.Uncertainty.warnings` (also
kept in the result, and in the command line's `result.json`).
"""

__all__ = ["FitWarning", "StartValueWarning", "IdentifiabilityWarning", "NoiseModelWarning"]


class FitWarning(UserWarning):
    """Base class of the fitting warnings (see the module docstring)."""


class StartValueWarning(FitWarning):
    """A free value does not start exactly where the scene has it (`Logit(clip=True)` moved
    entries at 0 or 1 inside the interval); the message names the parameter."""


class IdentifiabilityWarning(FitWarning):
    """The targets do not determine some free parameters separately: `JᵀJ` at the fit is
    rank-deficient or its condition number is huge. The message names the parameters of the
    weakest direction(s) (e.g. a material's `kd` and a light's intensity, which only enter
    as a product when `ks = 0`)."""


class NoiseModelWarning(FitWarning):
    """The residuals at the fit are spatially correlated well beyond the targets'
    quantisation noise (the model does not explain the images down to independent pixel
    noise), so the standard errors, which assume independent noise, may be too small; the
    message gives the estimated factor."""
