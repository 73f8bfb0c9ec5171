"""Fits never lie: non-convergence, non-finite losses and Ctrl-C are reported as such.

A light fit (tests/helpers.py) is driven into each failure: too few steps (`max_steps`), a
NaN in the target (`nan` at the first step: an error from `fit`, `stopped = "nan"` from the
driver), Ctrl-C during the fit (`interrupted`, through the real SIGINT handler when
the test runs in the main thread, and through the flag the handler sets otherwise). Each
result keeps the best values seen and says that it did not converge; `converged` is True
only for a fit that passed its convergence test. Driven to the rounding floor, a fit stops
there as `plateau` without waiting out its patience.
"""

import os
import signal
import threading

import numpy as np
import pytest

import fitting as ft
from diffrast import _interrupt
from fitting import driver
from helpers import light_fit_problem


@pytest.fixture(scope="module")
def problem():
    return light_fit_problem()


def _fit(objective, params, **kw):
    options = dict(solver=ft.make_solver("lm", rtol=1e-10, atol=1e-12), steps=30,
                   y0=np.zeros(params.size), patience=30,
                   frame_every=0, progress=False, uncertainty=False)
    options.update(kw)
    return ft.fit_objective(objective, **options)


def test_a_converged_fit_says_so(problem):
    params, objective, _ = problem
    result = _fit(objective, params, loss_rtol=1e-12)
    assert result.converged and result.stopped in driver.SUCCESS


def test_a_loss_at_the_rounding_floor_stops_without_waiting_out_the_patience(problem):
    # Improvements below 1e-10 of the first loss do not count, so once the loss is below
    # that floor the patience could only run out: the driver stops at the first such step.
    params, objective, _ = problem
    run = driver.run(objective, ft.make_solver("lm", rtol=1e-30, atol=1e-30),
                     np.zeros(params.size), max_steps=40, patience=30, progress=False,
                     frame_every=0)
    floor = 1e-10 * run.losses[0]
    assert run.stopped == "plateau" and run.stopped in driver.SUCCESS
    assert run.steps == len(run.losses) < 30
    assert run.losses[-1] <= floor and min(run.losses[:-1]) > floor
    assert run.loss <= run.losses[-1]


def test_too_few_steps_is_not_convergence(problem):
    params, objective, _ = problem
    result = _fit(objective, params, steps=2)
    assert result.stopped == "max_steps" and not result.converged
    assert result.loss < result.initial_loss  # the best point so far is kept


def test_a_nan_target_is_an_error_not_a_converged_fit(problem):
    params, objective, _ = problem
    target = np.asarray(objective.targets[0].rgb).copy()
    target[3, 4, 1] = np.nan
    with pytest.raises(FloatingPointError, match="not finite"):
        _fit(objective.with_targets([target]), params)


def test_the_driver_stops_on_a_non_finite_loss(problem):
    params, objective, _ = problem
    bad = objective.with_targets([np.full(np.shape(objective.targets[0].rgb), np.nan,
                                          np.float32)])
    run = driver.run(bad, ft.make_solver("lm", rtol=1e-10, atol=1e-12),  # as in _fit
                     np.zeros(params.size), max_steps=5, progress=False, frame_every=0)
    assert run.stopped == "nan" and run.losses == [] and run.steps == 1
    np.testing.assert_array_equal(run.y, np.zeros(params.size))  # nothing better was seen


def test_ctrl_c_stops_within_a_step_and_keeps_the_best_values(problem):
    params, objective, y_true = problem
    main = threading.current_thread() is threading.main_thread()
    before = signal.getsignal(signal.SIGINT)

    def interrupt(step, y, loss, aux):
        if step == 2:
            if main:  # the real signal, through the fit's SIGINT handler
                os.kill(os.getpid(), signal.SIGINT)
            else:  # what that handler does, where signals cannot be handled
                _interrupt.request()

    result = _fit(objective, params, callback=interrupt)
    assert result.stopped == "interrupted" and not result.converged
    assert result.steps == 2 and len(result.losses) == 2
    assert result.loss <= min(result.losses)
    assert signal.getsignal(signal.SIGINT) is before  # the handler is restored
    if not main:
        _interrupt.clear()  # (the handler's block clears it on exit)
    assert not driver.interrupted()
    again = _fit(objective, params, loss_rtol=1e-12)
    assert again.converged  # a new fit starts with the request cleared


def test_the_same_seed_gives_the_same_fit(problem):
    params, objective, _ = problem
    runs = [_fit(objective, params, steps=4, starts=3, start_steps=2, seed=seed, spread=0.2)
            for seed in (7, 7, 8)]
    np.testing.assert_array_equal(runs[0].y, runs[1].y)
    np.testing.assert_array_equal(runs[0].start_losses, runs[1].start_losses)
    assert not np.array_equal(runs[0].start_losses, runs[2].start_losses)


def test_ctrl_c_before_the_first_step_returns_the_start_as_the_best_values(problem):
    params, objective, _ = problem
    with _interrupt.deferred():
        _interrupt.request()  # e.g. pressed while the step compiled
        result = _fit(objective, params)
        assert not _interrupt.requested()  # honoured by the fit, so the caller can write
    assert result.stopped == "interrupted" and result.steps == 0 and not result.converged
    np.testing.assert_array_equal(result.y, np.zeros(params.size))
    assert result.loss == result.initial_loss and result.losses == []
