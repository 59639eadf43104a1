"""Speed of the Gymnasium environment against the simulator's own closed loop, in one run.

Prints:
  simulate_us_per_sample       ``runner.run`` of the default scenario (TDE, friction and
                               disturbances), wall time per 1 ms sample
  env_tde_us_per_step          the same scenario driven through ``PneumaticSEAEnv`` by
                               ``ControllerPolicy`` (TDE): policy + ``env.step`` per step
  env_steps_per_s              ``env.step`` alone, actions precomputed (no policy cost)
  env_step_to_simulate_sample_ratio   env_tde_us_per_step / simulate_us_per_sample: the same
                               physics, sensors and controller, so the ratio is the
                               environment's own overhead (issue 12 requires <= 1.5)
  vector_env_steps_per_s       not printed: the vector environment does not exist yet

Best of ``--repeats`` for each, interleaved, so a busy machine affects all alike.
"""

import argparse
import time

import numpy as np

from pneuseal_mj import envs, runner
from pneuseal_mj.callback import compiled_callback
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.simulation import Settings


def simulate_seconds_per_sample(pm, duration):
    result = runner.run(pm, settings=Settings(duration_s=duration))
    return result.wall_time_s / result.n_samples


def env_tde_seconds_per_step(env, policy):
    obs, info = env.reset(seed=0)
    policy.reset()
    n = 0
    t0 = time.perf_counter()
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        n += 1
        if terminated or truncated:
            break
    return (time.perf_counter() - t0) / n


def env_seconds_per_step(env, actions):
    env.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        if env.step(a)[2]:
            raise RuntimeError("the benchmark episode terminated early")
    return (time.perf_counter() - t0) / len(actions)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds per measurement")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    pm = PneumaticModel.load()
    compiled_callback()
    env = envs.PneumaticSEAEnv(model=pm, duration_s=args.duration)
    policy = envs.ControllerPolicy(env)
    n = env.n_steps
    # Small random forces around the TDE's holding force: the plant stays in its range.
    actions = np.random.default_rng(0).uniform(-20.0, 20.0, (n, 1))
    sim, tde, bare = [], [], []
    for _ in range(args.repeats):
        sim.append(simulate_seconds_per_sample(pm, args.duration))
        tde.append(env_tde_seconds_per_step(env, policy))
        bare.append(env_seconds_per_step(env, actions))
    s, t, b = min(sim), min(tde), min(bare)
    print(f"samples {n} per measurement, best of {args.repeats}")
    print(f"simulate_us_per_sample {s * 1e6:.2f}")
    print(f"env_tde_us_per_step {t * 1e6:.2f}")
    print(f"env_steps_per_s {1.0 / b:.0f}")
    print(f"env_step_to_simulate_sample_ratio {t / s:.3f}")
    print("vector_env_steps_per_s n/a (no vector environment yet: it waits for the batch engine)")


if __name__ == "__main__":
    main()
