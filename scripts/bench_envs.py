"""Speed of the Gymnasium environment against the simulator's own closed loop, in one run.

Prints:
  simulate_us_per_sample       ``runner.run`` of the default scenario (TDE, friction and
                               disturbances), wall time per 1 ms sample
  env_tde_us_per_step          the same scenario driven through ``PneumaticSEAEnv`` by
                               ``ControllerPolicy`` (TDE): policy + ``env.step`` per step
  env_steps_per_s              ``env.step`` alone, actions precomputed (no policy cost)
  env_step_to_simulate_sample_ratio   env_tde_us_per_step / simulate_us_per_sample: the same
                               physics, sensors and controller, so the ratio is the
                               environment's own overhead (the target is <= 1.5)
  vector_env_steps_per_s       ``PneumaticSEAVectorEnv`` with ``--num-envs`` (256) environments on
                               one batch (all threads), actions precomputed: environment steps
                               (environments x vector steps) per second
  vector_to_single_speedup     vector_env_steps_per_s / env_steps_per_s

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


def vector_seconds_per_env_step(vec, actions):
    vec.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        vec.step(a)
    return (time.perf_counter() - t0) / (len(actions) * vec.num_envs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds per measurement")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--num-envs", type=int, default=256, help="environments of the vector environment"
    )
    ap.add_argument("--vector-steps", type=int, default=200, help="vector steps per measurement")
    args = ap.parse_args(argv)
    pm = PneumaticModel.load()
    compiled_callback()
    env = envs.PneumaticSEAEnv(model=pm, duration_s=args.duration)
    policy = envs.ControllerPolicy(env)
    n = env.n_steps
    # Small random forces around the TDE's holding force: the plant stays in its range.
    actions = np.random.default_rng(0).uniform(-20.0, 20.0, (n, 1))
    # no episode ends inside the measurement: every step is a physics step
    vec = envs.PneumaticSEAVectorEnv(
        args.num_envs, model=pm, duration_s=args.vector_steps * 1e-3 + 1.0
    )
    vec_actions = np.random.default_rng(0).uniform(
        -20.0, 20.0, (args.vector_steps, args.num_envs, 1)
    )
    sim, tde, bare, vector = [], [], [], []
    for _ in range(args.repeats):
        sim.append(simulate_seconds_per_sample(pm, args.duration))
        tde.append(env_tde_seconds_per_step(env, policy))
        bare.append(env_seconds_per_step(env, actions))
        vector.append(vector_seconds_per_env_step(vec, vec_actions))
    nthread = vec.plant.batch.nthread
    vec.close()
    s, t, b, v = min(sim), min(tde), min(bare), min(vector)
    print(f"samples {n} per measurement, best of {args.repeats}")
    print(f"simulate_us_per_sample {s * 1e6:.2f}")
    print(f"env_tde_us_per_step {t * 1e6:.2f}")
    print(f"env_steps_per_s {1.0 / b:.0f}")
    print(f"env_step_to_simulate_sample_ratio {t / s:.3f}")
    print(f"vector_env_steps_per_s {1.0 / v:.0f} ({args.num_envs} environments, {nthread} threads)")
    print(f"vector_to_single_speedup {b / v:.2f}")


if __name__ == "__main__":
    main()
