"""STAND-IN models: the upstream networks' call signatures and output shapes, with outputs
computed from the ground truth of a ``gluemap synth`` scene (optionally with noise). They let
the adapters' real conversion code run end to end without weights; they are never a default
and never reported as the real model."""
