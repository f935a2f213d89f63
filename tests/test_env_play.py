"""Keyboard play of the UAV env: the key mapping for gymnasium.utils.play (no window is opened)."""

import gymnasium as gym
import pytest

import uav_env  # noqa: F401  # registers the ids
from uav_env import UAVObstacleAvoidanceEnv

LEFT, RIGHT, FORWARD = 0, 1, 2


def test_keys_to_action_mapping():
    env = UAVObstacleAvoidanceEnv(image_size=16, n_obstacles=0)
    mapping = env.get_keys_to_action()
    env.close()
    assert mapping == {
        (UAVObstacleAvoidanceEnv.KEY_LEFT,): LEFT,
        (ord("a"),): LEFT,
        (UAVObstacleAvoidanceEnv.KEY_RIGHT,): RIGHT,
        (ord("d"),): RIGHT,
        (UAVObstacleAvoidanceEnv.KEY_UP,): FORWARD,
        (ord("w"),): FORWARD,
    }
    assert sorted(set(mapping.values())) == [LEFT, RIGHT, FORWARD]  # every action has a key


def test_keys_to_action_through_wrappers():
    """``play`` finds the mapping through gym.make's wrappers, and every action is valid."""
    env = gym.make("UAVObstacleAvoidanceSmall-v0", render_mode="rgb_array")
    assert env.has_wrapper_attr("get_keys_to_action")
    mapping = env.get_wrapper_attr("get_keys_to_action")()
    assert all(isinstance(k, tuple) and all(isinstance(c, int) for c in k) for k in mapping)
    assert all(env.action_space.contains(a) for a in mapping.values())
    env.close()


def test_key_codes_are_pygames():
    pygame = pytest.importorskip("pygame")
    assert UAVObstacleAvoidanceEnv.KEY_LEFT == pygame.K_LEFT
    assert UAVObstacleAvoidanceEnv.KEY_RIGHT == pygame.K_RIGHT
    assert UAVObstacleAvoidanceEnv.KEY_UP == pygame.K_UP
    assert ord("a") == pygame.K_a and ord("d") == pygame.K_d and ord("w") == pygame.K_w


# gymnasium's play module tries matplotlib's TkAgg backend at import and warns "matplotlib is not installed".
@pytest.mark.filterwarnings("ignore:.*matplotlib is not installed:UserWarning")
def test_play_turn_based_steps_only_on_keys(monkeypatch):
    """gymnasium's ``play`` (dummy video driver): a press of 'up' is one forward step, no key is no step."""
    pygame = pytest.importorskip("pygame")
    from gymnasium.utils import play as play_module

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    key_up = UAVObstacleAvoidanceEnv.KEY_UP
    events = iter(
        [
            [pygame.event.Event(pygame.KEYDOWN, key=key_up)],
            [pygame.event.Event(pygame.KEYUP, key=key_up)],
            [],  # a frame with no key: turn-based play does not step
            [pygame.event.Event(pygame.QUIT)],
        ]
    )
    monkeypatch.setattr(pygame.event, "get", lambda: next(events))
    actions = []
    env = gym.make("UAVObstacleAvoidanceSmall-v0", render_mode="rgb_array", image_size=16, n_obstacles=0)
    play_module.play(env, fps=100, wait_on_player=True, callback=lambda *args: actions.append(int(args[2])))
    env.close()
    assert actions == [FORWARD]
