"""linkvla.train: the paper's training objectives and the loop that trains the tiny preset on linkvla.sim."""
