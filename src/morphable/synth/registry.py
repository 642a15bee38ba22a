"""Which priors there are, and how a name or a file becomes one: :func:`load_prior`.

The one place that knows every prior module, so that the priors themselves
(:mod:`~morphable.synth.priors` below :mod:`~morphable.synth.procedural`,
:mod:`~morphable.synth.ict` and :mod:`~morphable.synth.varied`) import one way.
"""

from __future__ import annotations

import os
from pathlib import Path

from morphable.synth.ict import ict_prior
from morphable.synth.priors import FacePrior
from morphable.synth.procedural import procedural_prior
from morphable.synth.varied import varied_prior

__all__ = ["PRIOR_NAMES", "load_prior", "prior_spec"]

#: Built-in prior names; anything else is the path of an ICT-FaceKit ``.npz``, and
#: ``varied:<path>`` the varied population over that ICT-FaceKit model.
PRIOR_NAMES = ("procedural", "varied")
_VARIED_OVER = "varied:"


def load_prior(prior: str | Path | FacePrior, **options) -> FacePrior:
    """The prior named by ``prior``.

    ``"procedural"``; ``"varied"`` (:func:`~morphable.synth.varied.varied_prior` over the
    procedural prior); ``"varied:<path>"`` (the varied population over an ICT-FaceKit
    model); or the path of an ICT-FaceKit ``.npz``. A :class:`FacePrior` object is
    returned unchanged. ``options`` go to the (base) prior's constructor.
    """
    if isinstance(prior, FacePrior):
        return prior
    text = str(prior)
    if isinstance(prior, str) and text == "procedural":
        return procedural_prior(**options)
    if isinstance(prior, str) and text == "varied":
        return varied_prior(procedural_prior(**options))
    if isinstance(prior, str) and text.startswith(_VARIED_OVER):
        return varied_prior(ict_prior(Path(text[len(_VARIED_OVER) :]), **options))
    return ict_prior(Path(prior), **options)


def prior_spec(prior: str | os.PathLike) -> str:
    """``prior`` as a string :func:`load_prior` reads alike from any working directory
    (and in worker processes): built-in names as they are, paths (also after
    ``varied:``) made absolute.

    Examples
    --------
    >>> prior_spec("procedural")
    'procedural'
    >>> prior_spec("varied:ict.npz") == "varied:" + str(Path("ict.npz").resolve())
    True
    """
    text = str(prior)
    if text in PRIOR_NAMES:
        return text
    if text.startswith(_VARIED_OVER):
        return _VARIED_OVER + str(Path(text[len(_VARIED_OVER) :]).resolve())
    return str(Path(prior).resolve())
