"""nutsedge train: materials, synthesis, NSPM, model, training and evaluation."""
