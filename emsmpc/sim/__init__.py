"""The bench around a controller: the plant, sensors, and (later) the closed loop."""
