"""sorl: survival-oriented reinforcement learning."""
