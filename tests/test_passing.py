"""Passing a robot coming head-on (tests/passing_trials.py): the three local planners side by side against
the cooperative, the straight (never yields) and the random opponent, for the small robots and for two
bases. The bar, for all three planners: never a collision, >= 90 % success. (The barrier filter is given
the opponent's measured twist and a bound on its acceleration; before, it counted it as standing and ran
into every opponent that kept coming.)

FLOORLOOP_PASSING_TRIALS sets the trials per planner and policy (make scenarios: 100; here 3);
FLOORLOOP_PASSING_FAMILIES the seed families run (passing_trials.SEED_FAMILIES; here the tuning and the
held-out seeds, each printed in its own table)."""
import os

import pytest
from laser_figures import figures_dir, trajectories_figure
from passing_trials import SEED_FAMILIES, kinds, print_table, run_table, run_trial

TRIALS = int(os.environ.get("FLOORLOOP_PASSING_TRIALS", "3"))
FAMILIES = os.environ.get("FLOORLOOP_PASSING_FAMILIES", "tuning,held-out").split(",")
SAFE_PLANNERS = ("barrier", "dwa", "dwa_passing")


@pytest.mark.parametrize("family", FAMILIES)
def test_the_planners_pass_every_opponent_without_collision(family):
    assert family in SEED_FAMILIES, f"FLOORLOOP_PASSING_FAMILIES: one of {', '.join(SEED_FAMILIES)}, not {family!r}"
    results = run_table(TRIALS, family=family)
    print_table(results, TRIALS, family)
    for (kind, policy, planner), runs in results.items():
        if planner in SAFE_PLANNERS:
            separation = min(r.min_separation_m for r in runs)
            print(f"{family}: {kind} vs {policy}: {planner} min separation {separation:.3f} m "
                  f"(collision below {kinds()[kind].kinematics.collision_distance_m:.3f} m), "
                  f"success {sum(r.success for r in runs)}/{len(runs)}")
            assert not any(r.collided for r in runs)  # the bar: never below the collision distance
            assert sum(r.success for r in runs) >= 0.9 * len(runs)
    # The reference's failure case: a straight opponent, handled by giving way (no collision, goal reached).
    for kind in kinds():
        assert all(r.success for r in results[(kind, "straight", "dwa_passing")])


def test_passing_trajectories_picture(tmp_path):
    kind = kinds()["small robots"]
    runs = [(f"{planner} vs {policy}", *(lambda t: (t.own, t.other))(run_trial(planner, policy, kind, 7)))
            for policy in ("straight", "cooperative", "random") for planner in ("barrier", "dwa_passing")]
    path = trajectories_figure(figures_dir(tmp_path) / "passing_small_robots.png", runs,
                               "passing, small robots (own: blue, opponent: red)")
    assert path.stat().st_size > 0
    print(f"picture: {path}")
    kind = kinds()["two bases"]
    runs = [(f"{planner} vs {policy}", *(lambda t: (t.own, t.other))(run_trial(planner, policy, kind, 7)))
            for policy in ("straight", "random") for planner in ("barrier", "dwa", "dwa_passing")]
    path = trajectories_figure(figures_dir(tmp_path) / "passing_two_bases.png", runs,
                               "passing, two MiR bases (own: blue, opponent: red)")
    assert path.stat().st_size > 0
    print(f"picture: {path}")
