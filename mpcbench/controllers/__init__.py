"""Numeric controllers: a formulation's per-step computation behind one interface."""

from mpcbench.controllers.base import Bounds, Controller, StepResult

__all__ = ["Bounds", "Controller", "StepResult"]
