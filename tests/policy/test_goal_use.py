"""The policy uses its goal (issue 9, item 12).

Two goals in the same initial scene need opposite actions, and the first observation is the same
for both: a policy can only be right on both by reading its goal. Scenes 1000+ are held out (the
policies train on scenes 0-39). The goal-blind control is the same network trained on the same
observations and actions with one constant goal, and tested with it: blind by construction, it
scores exactly one half on every CPU, so the task cannot be solved without the goal. (A control
trained on shuffled goals kept a goal input whose weights noise set; it scored 0.70 on an AVX2
EPYC against 0.5-0.65 elsewhere: issue 28.)
"""

from sketchify.policy import Policy

from .goal_use import first_step_direction_accuracy, shared_goal_use_policies

HELD_OUT = range(1000, 1020)


def test_trained_policy_follows_its_goal_and_a_goal_blind_one_cannot(tmp_path_factory):
    # Trained by sketchify.policy.train (tiny preset, 32 px, 120 steps): see goal_use.py.
    policies = shared_goal_use_policies(tmp_path_factory)
    follows, blind = Policy.load(policies["follows"]), Policy.load(policies["blind"])
    follows_acc = first_step_direction_accuracy(follows, HELD_OUT)
    blind_acc = first_step_direction_accuracy(blind, HELD_OUT, constant_goal=True)
    assert follows_acc >= 0.9, f"goal-following policy: {follows_acc:.2f} of held-out cases right"
    assert blind_acc == 0.5, f"goal-blind policy: {blind_acc:.2f}"


def test_a_policy_that_ignores_its_goal_scores_one_half(tmp_path):
    # The measure itself: whatever a goal-ignoring policy does at step 0, it does for both goals.
    class IgnoresGoal:
        goal_modality = "sketch"

        def reset(self, goal):
            pass

        def act(self, observation):
            return [float(observation[:, :32].mean() > observation[:, 32:].mean()) - 0.5]

    assert first_step_direction_accuracy(IgnoresGoal(), HELD_OUT) == 0.5
