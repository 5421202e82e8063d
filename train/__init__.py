"""train: dataset generation, IRL weight estimation, AIS model training and SB3 training."""
