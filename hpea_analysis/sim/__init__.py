"""The closed loop: simulate(plant, controller, reference), its results, the golden runs, references and the trajectory family."""
