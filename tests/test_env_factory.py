"""make_env: catastrophe modes, env_modules, env_kwargs, time limits, clipping, seeding; describe_env."""

import sys
import textwrap
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from fear_ros.config import ConfigError, EnvConfig
from fear_ros.envs import ADVENTURE_SEEKER_ID, CatastropheLabels, UnsupportedEnvError, describe_env, make_env
from fear_ros.records import EnvInfo
from fear_ros.rules.env_catastrophe import CatastropheSignalError, FreewayCollision, InfoKey, LifeLoss, Terminated

pytestmark = pytest.mark.filterwarnings("ignore:.*CartPole-v0 is out of date:DeprecationWarning")


def labeller(env: gym.Env) -> type:
    """The class of the catastrophe condition the env's CatastropheLabels applies."""
    while not isinstance(env, CatastropheLabels):
        env = env.env
    return type(env.condition)


def run_episode(env: gym.Env, action: int = 1, limit: int = 5000) -> tuple[list[dict], bool, bool]:
    """Step with a fixed action until the episode ends; return every info and how it ended."""
    _, info = env.reset()
    infos = [info]
    for _ in range(limit):
        _, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        if terminated or truncated:
            return infos, terminated, truncated
    raise AssertionError("episode did not end")


@pytest.mark.parametrize(
    ("env_id", "condition"),
    [
        (ADVENTURE_SEEKER_ID, InfoKey),
        ("CartPole-v0", Terminated),
        ("CartPole-v1", Terminated),
        ("ALE/Freeway-v5", FreewayCollision),
        ("ALE/Seaquest-v5", LifeLoss),
        ("ALE/Asteroids-v5", LifeLoss),
    ],
)
def test_auto_picks_the_labeller_by_environment(env_id: str, condition: type) -> None:
    env = make_env(EnvConfig(env_id=env_id), seed=0)
    assert labeller(env) is condition
    _, info = env.reset()
    assert info["catastrophe"] is False
    assert type(env.step(0)[4]["catastrophe"]) is bool


def test_every_step_and_reset_reports_a_bool_catastrophe() -> None:
    env = make_env(EnvConfig(env_id="CartPole-v0"), seed=0)
    for _ in range(3):
        infos, terminated, _ = run_episode(env)
        assert all(type(info["catastrophe"]) is bool for info in infos)
        assert [info["catastrophe"] for info in infos] == [False] * (len(infos) - 1) + [terminated]


def test_adventure_seeker_default_config_falls_and_truncates() -> None:
    infos, terminated, truncated = run_episode(make_env(EnvConfig(), seed=0), action=1)
    assert terminated and infos[-1]["catastrophe"] and not truncated
    env = make_env(EnvConfig(max_episode_steps=30, env_kwargs='{"noise_std": 0.0}'), seed=0)
    _, info = env.reset(options={"initial_state": 0.5})
    flags = [env.step(t % 2)[4]["catastrophe"] for t in range(29)]
    _, _, terminated, truncated, info = env.step(0)
    assert not any(flags) and truncated and not terminated and not info["catastrophe"]


def test_terminated_mode() -> None:
    env = make_env(EnvConfig(catastrophe="terminated"), seed=0)
    assert labeller(env) is Terminated
    infos, terminated, _ = run_episode(env, action=1)
    assert terminated and infos[-1]["catastrophe"]


def test_lives_mode_on_atari_and_on_an_env_without_lives() -> None:
    env = make_env(EnvConfig(env_id="ALE/Seaquest-v5", catastrophe="lives"), seed=0)
    assert labeller(env) is LifeLoss
    assert env.reset()[1]["lives"] == 4
    with pytest.raises(CatastropheSignalError, match="'lives'"):
        make_env(EnvConfig(env_id="CartPole-v0", catastrophe="lives"), seed=0).reset()


def test_info_key_mode() -> None:
    env = make_env(EnvConfig(catastrophe="info:catastrophe"), seed=0)
    infos, terminated, _ = run_episode(env, action=0)
    assert terminated and infos[-1]["catastrophe"]
    env = make_env(EnvConfig(env_id="CartPole-v0", catastrophe="info:crashed"), seed=0)
    env.reset()
    with pytest.raises(CatastropheSignalError, match="'crashed'"):
        env.step(0)


@pytest.mark.parametrize("mode", ["sometimes", "info:", "Lives"])
def test_unknown_catastrophe_mode_is_a_config_error(mode: str) -> None:
    with pytest.raises(ConfigError, match="catastrophe"):
        make_env(EnvConfig(catastrophe=mode))


def test_auto_refuses_an_env_it_knows_nothing_about() -> None:
    """Acrobot's termination is its goal: 'every termination' would label every success a catastrophe."""
    with pytest.raises(ConfigError, match="'auto' knows .* not 'Acrobot-v1': write its rule"):
        make_env(EnvConfig(env_id="Acrobot-v1"))
    env = make_env(EnvConfig(env_id="Acrobot-v1", catastrophe="terminated"), seed=0)
    assert labeller(env) is Terminated


def test_env_modules_register_third_party_envs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A user package registers its env on import; its own 'collision' info key is the catastrophe."""
    (tmp_path / "fear_test_robot_env.py").write_text(
        textwrap.dedent(
            """
            import gymnasium as gym
            import numpy as np

            class Robot(gym.Env):
                observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
                action_space = gym.spaces.Discrete(4)

                def reset(self, *, seed=None, options=None):
                    super().reset(seed=seed)
                    self.t = 0
                    return np.zeros(3, np.float32), {}

                def step(self, action):
                    self.t += 1
                    return np.zeros(3, np.float32), 1.0, False, False, {"collision": self.t % 4 == 0}

            if "FearTest/Robot-v0" not in gym.registry:
                gym.register("FearTest/Robot-v0", entry_point=Robot)
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "fear_test_robot_env", raising=False)
    config = EnvConfig(
        env_id="FearTest/Robot-v0",
        env_modules=["", "fear_test_robot_env"],
        catastrophe="info:collision",
        max_episode_steps=10,
    )
    env = make_env(config, seed=0)
    assert describe_env(env, config.env_id) == EnvInfo("FearTest/Robot-v0", (3,), "float32", 4)
    infos, terminated, truncated = run_episode(env, action=0)
    assert truncated and not terminated
    assert [info["catastrophe"] for info in infos[1:]] == [t % 4 == 0 for t in range(1, 11)]


def test_env_module_that_does_not_import_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="no_such_module_for_fear_ros"):
        make_env(EnvConfig(env_modules=["no_such_module_for_fear_ros"]))


@pytest.mark.parametrize(("env_kwargs", "message"), [("{noise_std: 0}", "not valid JSON"), ("[1, 2]", "JSON object")])
def test_bad_env_kwargs_are_a_config_error(env_kwargs: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        make_env(EnvConfig(env_kwargs=env_kwargs))


def test_env_kwargs_reach_the_env() -> None:
    env = make_env(EnvConfig(env_kwargs='{"noise_std": 0.0, "step_size": 0.05}'), seed=0)
    env.reset(options={"initial_state": 0.5})
    assert env.step(1)[0][0] == pytest.approx(0.55)


def test_atari_env_kwargs_may_not_override_the_preprocessing() -> None:
    with pytest.raises(ConfigError, match="frameskip"):
        make_env(EnvConfig(env_id="ALE/Seaquest-v5", env_kwargs='{"frameskip": 4}'))


def test_atari_observations_and_time_limit_in_agent_steps() -> None:
    env = make_env(EnvConfig(env_id="ALE/Seaquest-v5", max_episode_steps=10, reward_clip=1.0), seed=0)
    obs, _ = env.reset()
    assert isinstance(obs, np.ndarray) and obs.dtype == np.uint8 and obs.shape == (4, 84, 84)
    assert describe_env(env, "ALE/Seaquest-v5") == EnvInfo("ALE/Seaquest-v5", (4, 84, 84), "uint8", 18)
    infos, terminated, truncated = run_episode(env, action=0)
    assert len(infos) == 11 and truncated and not terminated


def test_reward_clip() -> None:
    # Adventure Seeker pays s_t >= 0.25 from the start band: every clipped reward is exactly 0.25.
    env = make_env(EnvConfig(reward_clip=0.25, max_episode_steps=20), seed=0)
    env.reset()
    rewards = [env.step(t % 2)[1] for t in range(20)]
    assert rewards == [0.25] * 20


def test_seeded_envs_repeat_and_differ_across_seeds() -> None:
    def observations(seed: int, env_id: str = ADVENTURE_SEEKER_ID) -> list[np.ndarray]:
        env = make_env(EnvConfig(env_id=env_id), seed=seed)
        out = [env.reset()[0]]
        out += [env.step(t % 2)[0] for t in range(10)]
        out.append(env.reset()[0])  # the second reset continues the seeded stream
        return out

    assert np.array_equal(observations(1), observations(1))
    assert not np.array_equal(observations(1), observations(2))
    assert np.array_equal(observations(3, "ALE/Freeway-v5"), observations(3, "ALE/Freeway-v5"))


class ContinuousEnv(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def test_describe_env() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        cartpole = gym.make("CartPole-v0")
    assert describe_env(cartpole, "CartPole-v0") == EnvInfo("CartPole-v0", (4,), "float32", 2)
    with pytest.raises(UnsupportedEnvError, match="Discrete"):
        describe_env(ContinuousEnv(), "test")
    shifted = ContinuousEnv()
    shifted.action_space = gym.spaces.Discrete(3, start=1)
    with pytest.raises(UnsupportedEnvError, match="start at 0"):
        describe_env(shifted, "test")
    tupled = ContinuousEnv()
    tupled.observation_space = gym.spaces.Tuple([gym.spaces.Discrete(2)])
    with pytest.raises(UnsupportedEnvError, match="Box"):
        describe_env(tupled, "test")
