"""The simulated world: terrain, crowd, robot body, sensors from the world."""
