"""`python -m diffrast`: the renderer's command line (`render`; the `diffrast` console
script and `python -m fitting.app` add `fit` and `demo`)."""

import sys

try:
    from diffrast.cli import run
except KeyboardInterrupt:  # Ctrl-C while JAX is still being imported
    print("diffrast: error: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

if __name__ == "__main__":
    run()
