"""The application layer: everything that knows files and terminals.

`cli` (the `diffrast` command: `render` from `diffrast.cli`, plus `fit` and `demo`), `free`
(the `--free` names → `fitting.Free` selections), `scenes` (scene files ↔ fittable scenes),
`outputs` (a fit's output folder), `report` (comparison and loss-curve images), `demo`.
It imports `fitting` and `diffrast`; neither imports it.
"""
