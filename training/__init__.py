"""Making the shipped models, offline: the dense network's training data and loop (synthetic renders
and the Car Parts photos), and the vehicle model's CAD alignment and basis building. Nothing here
runs during a capture."""
