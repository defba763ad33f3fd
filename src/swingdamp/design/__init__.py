"""From a model set to controllers: the specs of the controller kinds, the factory, delay margins,
the weights carried to the payload; returns a typed Design."""
