"""Step 2 of STMR: RGB frame + the instruction's landmark words -> labelled masks for the map.

``types.py`` (Instance, Perception, the Perceptor protocol), ``matching.py`` (TF-IDF and the other
measured matchers), ``ground_truth.py`` (the simulator's perceptor), ``worker.py`` (newest frame
wins, in a worker thread); the model adapters (``onnx_models.py``, ``remote.py``) follow.
"""
