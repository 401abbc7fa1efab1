import numpy as np

from ans_debit.agent.oracle import ShortestPathAgent
from ans_debit.runs.episode_sets import stratified_order
from ans_debit.runs.metrics import episode_metrics
from ans_debit.sim.envs import ImageNavEnv, shipped_episodes
from ans_debit.sim.privileged import EnvPrivileged


def test_shortest_path_agent_succeeds_on_val_episodes():
    eps = stratified_order(shipped_episodes("val"))[:14]
    env = ImageNavEnv(episodes=eps)
    agent = ShortestPathAgent()
    ms = []
    for i in range(len(eps)):
        _, info = env.reset(seed=i, options={"episode_index": i})
        agent.reset(i, EnvPrivileged(env))
        d0, steps, term = info["geodesic_distance"], 0, False
        while not term and steps < 1000:
            _, _, term, _, info = env.step(agent.act())
            steps += 1
        ms.append(episode_metrics(term, d0, info["geodesic_distance"], info["path_length"], steps))
    sr = np.mean([m.success for m in ms])
    spl = np.mean([m.spl for m in ms])
    assert sr >= 0.9 and spl >= 0.8, (sr, spl)
