"""Flattening faces into 2D: Taubin circle fit and cylindrical unwrapping (thesis 5.2)."""

from morphable.flatten.cylinder_fit import Circle, taubin_circle_fit
from morphable.flatten.unwrap import fit_cylindrical_unwrap

__all__ = ["Circle", "fit_cylindrical_unwrap", "taubin_circle_fit"]
