"""Write tests/data/csaes_cartpole_format<FORMAT_VERSION>.zip and its .expected.npz (run from the repository root:
``python tests/data/make_fixtures.py``). Only for a new file format: a committed fixture is the proof that files of
its format still load, so it is never regenerated for the same format."""

import pathlib

import numpy as np

from sb3_es import CSAES
from sb3_es.common.serialization import FORMAT_VERSION

if __name__ == "__main__":
    folder = pathlib.Path(__file__).parent
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    model.learn(300)
    name = f"csaes_cartpole_format{FORMAT_VERSION}"
    model.save(folder / f"{name}.zip")
    strategy = model.strategy
    np.savez(folder / f"{name}.expected.npz", generation=strategy.generation, num_timesteps=model.num_timesteps,
             sigma=strategy.sigma, mean=strategy.mean, next_ask=strategy.ask())  # fmt: skip
    print(f"wrote {name}.zip: generation {strategy.generation}, {model.num_timesteps} steps")
