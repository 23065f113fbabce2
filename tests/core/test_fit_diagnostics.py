"""FitDiagnostics: the final Ec and convergence of the stages that ran, and the flat record the result
files hold (key order and values as the fitter's stages wrote them one after the other)."""

from __future__ import annotations

import dataclasses

import pytest

from core.types import EnergyTerms, FitDiagnostics, LmTerms, YawChoice

PNP = FitDiagnostics(pnp_median_px=2.5, inlier_ratio=0.75)
LM = LmTerms(ec=0.4, cost=1.5, converged=True, esize=0.2, ebox=0.1)
SIL = EnergyTerms(ec=0.3, es=0.05, er=0.01, etype=0.02, eprior=0.5, esize=0.25, e=1.2)


def test_pnp_only_has_no_ec_and_counts_as_converged():
    assert PNP.ec is None and PNP.converged
    assert PNP.as_dict() == {"pnp_median_px": 2.5, "inlier_ratio": 0.75}


def test_the_last_solve_gives_ec_and_lm_gives_convergence():
    lm = dataclasses.replace(PNP, lm=LM)
    assert lm.ec == 0.4 and lm.converged
    assert not dataclasses.replace(PNP, lm=dataclasses.replace(LM, converged=False)).converged
    assert dataclasses.replace(lm, silhouette=SIL).ec == 0.3


def test_flat_record_keeps_the_order_and_later_values_replace_earlier_ones_in_place():
    full = FitDiagnostics(pnp_median_px=2.5, inlier_ratio=0.75, yaw=YawChoice(turn=1, margin=0.8), lm=LM,
                          layout_inconsistency=0.1, silhouette=SIL)
    d = full.as_dict()
    assert list(d) == ["pnp_median_px", "inlier_ratio", "hypothesis", "hypothesis_margin", "Ec", "E_lm",
                       "converged", "Esize", "Ebox", "layout_inconsistency", "Es", "Er", "Etype", "Eprior", "E"]
    assert d["Ec"] == 0.3 and d["Esize"] == 0.25 and d["hypothesis"] == 1.0 and d["converged"] == 1.0
    assert all(type(v) is float for v in d.values())


def test_no_finite_turn_has_no_margin_and_an_lm_without_size_or_box_terms_writes_none():
    d = FitDiagnostics(pnp_median_px=1.0, inlier_ratio=1.0, yaw=YawChoice(turn=-1),
                       lm=LmTerms(ec=0.5, cost=0.6, converged=False), silhouette=SIL).as_dict()
    assert d["hypothesis"] == -1.0 and "hypothesis_margin" not in d and "Ebox" not in d
    # Without an LM size term the silhouette step's Esize comes after its Eprior.
    assert list(d)[-3:] == ["Eprior", "Esize", "E"] and d["converged"] == 0.0


def test_diagnostics_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PNP.inlier_ratio = 1.0
