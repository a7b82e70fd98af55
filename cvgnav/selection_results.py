"""What the model selection returns: its candidates and its choice (re-exported by :mod:`cvgnav.model_selection`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from cvgnav.adaptive import WALK_GROUPS, WalkAdaptation
from cvgnav.ekf_settings import EkfSettings

__all__ = ["SELECTION_MARGIN", "Candidate", "ModelSelection"]

SELECTION_MARGIN = 6.0
"""BIC decrease a group must bring to be kept: "strong" evidence, 2 ln B > 6 (Kass and Raftery 1995)."""


@dataclass(frozen=True)
class Candidate:
    """One model the selection ran.

    Attributes
    ----------
    name : str
        ``"base"`` plus groups.
    states : tuple of str
        Its state names.
    log_likelihood : float
        ln L of its run on the selection's prefix.
    updates : int
        n, the reference updates of that run.
    bic : float
        -2 ln L + k ln n, k = ``len(states)`` (inf when ln L is -inf).
    """

    name: str
    states: tuple[str, ...]
    log_likelihood: float
    updates: int
    bic: float

    def evidence(self) -> dict:
        """The candidate's entry in the summary's ``error_model_evidence``.

        Returns
        -------
        dict
            ``bic``, ``log_likelihood``, ``states`` (their number), JSON-ready.
        """
        finite = math.isfinite(self.bic)
        return {
            "bic": self.bic if finite else None,
            "log_likelihood": self.log_likelihood if finite else None,
            "states": len(self.states),
        }


@dataclass(frozen=True, eq=False)
class ModelSelection:
    """The outcome of :func:`select_model`.

    Attributes
    ----------
    chosen : Candidate
        The model kept.
    candidates : tuple of Candidate
        Every model run, in the order run.
    settings : EkfSettings
        The settings with the chosen model's option knobs on.
    samples : int
        Samples the selection ran on (:func:`selection_prefix`).
    whole : bool
        Whether those are all the samples.
    adaptation : WalkAdaptation or None
        The walks estimated on the model the forward search chose
        (:func:`cvgnav.adaptive.adapt_walks`; None with ``adaptive_walks`` off).
    recheck : WalkAdaptation or None
        The walks estimated again on the model kept when, with the adapted
        walks, added groups no longer paid for themselves and were dropped.
    rechecked : tuple of Candidate
        The candidates of that backward check (with the adapted walks), in the order run.
    """

    chosen: Candidate
    candidates: tuple[Candidate, ...]
    settings: EkfSettings
    samples: int
    whole: bool
    adaptation: WalkAdaptation | None = None
    recheck: WalkAdaptation | None = None
    rechecked: tuple[Candidate, ...] = ()

    def evidence(self, how: str = "auto") -> dict:
        """The summary's ``error_model_evidence``.

        Parameters
        ----------
        how : str
            ``"auto"`` (the model was chosen here) or ``"explicit"`` (run to
            check an explicit model).

        Returns
        -------
        dict
            ``selection``, ``criterion``, ``winner``, ``samples``,
            ``reference_samples``, ``whole_log`` and ``candidates`` (name ->
            :meth:`Candidate.evidence`); with adaptive walks ``walk_adaptation``
            (:meth:`cvgnav.adaptive.WalkAdaptation.evidence`, the last one run),
            ``walk_scales`` (group -> the product of the scales kept) and
            ``recheck_candidates`` (the backward check with the adapted walks: name ->
            :meth:`Candidate.evidence`; empty when no group was dropped).
        """
        extra = {}
        if self.adaptation is not None:
            last = self.recheck or self.adaptation
            extra["walk_adaptation"] = last.evidence()
            extra["recheck_candidates"] = {c.name: c.evidence() for c in self.rechecked}
            extra["walk_scales"] = {
                name: self.adaptation.scales.get(name, 1.0)
                * (self.recheck.scales.get(name, 1.0) if self.recheck else 1.0)
                for name, _ in WALK_GROUPS
                if name in self.adaptation.scales or (self.recheck and name in self.recheck.scales)
            }
        return {
            "selection": how,
            "criterion": "BIC = -2 ln L + k ln n (innovation log-likelihood without the gate, k states, "
            f"n reference updates); a group is kept when it lowers the BIC by more than {SELECTION_MARGIN:g}",
            "winner": self.chosen.name,
            "samples": self.samples,
            "reference_samples": self.chosen.updates,
            "whole_log": self.whole,
            "candidates": {c.name: c.evidence() for c in self.candidates},
            **extra,
        }
