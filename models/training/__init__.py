"""The offline half of the models: data, label rollouts, training, evaluation, model cards, ONNX export.

May use the simulator (`sim_bridge`) and torch; nothing on the flight path imports it."""
