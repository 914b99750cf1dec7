"""The control benchmark (the paper's Table III): :mod:`.study` runs controllers in wind over
seeds, :mod:`.figures` draws the figure-eight runs, :mod:`.rl` trains PPO on the envs."""
