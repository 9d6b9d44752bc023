"""What the sim plugin declares it can simulate (its registrations' ``Simulation``) is real: each
name is of its type's role, each change and setting is one of the type's own settings, and its
frames carry the truth the Frame contract documents."""

import pytest

from dropwatch.api import Condition, ErrorSource, Frame, TruthKey

ROLES = ("stage", "strobe", "camera", "alarm")


@pytest.mark.parametrize("role", ROLES)
def test_every_declared_name_is_of_the_types_role(registry, role):
    sim = registry.get(role, "sim").simulation
    assert sim is not None
    assert all(name.role == role for name in [*sim.error_sources, *sim.conditions])
    assert sim.applies_corrections == (role == "alarm")


@pytest.mark.parametrize("role", ROLES)
def test_every_change_and_setting_is_a_setting_of_the_type(registry, role):
    registration = registry.get(role, "sim")
    model, sim = registration.settings, registration.simulation
    for source, change in sim.error_sources.items():
        off = model.model_validate(change)  # unknown keys and bad values are errors
        assert {k: getattr(off, k) for k in change} == {
            k: tuple(v) if isinstance(v, list) else v for k, v in change.items()}, source
    for condition, setting in sim.conditions.items():
        assert setting in model.model_fields, condition


def test_the_roles_together_cover_every_name_the_core_defines(registry):
    sims = [registry.get(role, "sim").simulation for role in ROLES]
    assert {n for s in sims for n in s.error_sources} == set(ErrorSource)
    assert {n for s in sims for n in s.conditions} == set(Condition)


def test_a_frame_carries_every_documented_truth_key(make_rig, shoot):
    stage, strobe, camera, _ = make_rig()
    truth = shoot(strobe, camera).truth
    # ``nozzles`` is a head's (tests/plugins/sim/test_sim_head.py); one nozzle has the rest.
    assert set(TruthKey) - {TruthKey.NOZZLES} <= set(truth)
    assert TruthKey.NOZZLES not in truth
    assert len(truth[TruthKey.DROPLET_UM]) == len(truth[TruthKey.STAGE_UM]) == 3
    assert truth[TruthKey.PRESENT] is True
    assert set(truth[TruthKey.CENTRES_PX]) == set(truth[TruthKey.DIAMETER_PX]) == {"real",
                                                                                 "mirror"}
    # The keys are plain strings to whoever reads them.
    assert truth["centres_px"] is truth[TruthKey.CENTRES_PX]
    for key in TruthKey:
        assert f"``{key.value}``" in Frame.__doc__, f"Frame's docstring does not document {key}"
