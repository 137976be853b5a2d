"""The training-free edge method."""
