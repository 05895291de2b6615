"""Step 2 of STMR: RGB frame + the instruction's landmark words -> labelled masks for the map.

``types.py`` (Instance, Perception, the Perceptor protocol), ``matching.py`` (TF-IDF and the other
measured matchers), ``ground_truth.py`` (the simulator's perceptor), ``onnx_models.py`` (Grounding
DINO / OWL-ViT + SAM through onnxruntime; the only onnxruntime import) with ``manifest.py`` and the
pure ``processing.py``, ``remote.py`` (a KServe v2 ground station; codec in ``kserve.py``, test
server in ``fake_station.py``), ``tiny_models.py`` (stand-in models for tests and benchmarks) and
``worker.py`` (the perception stage: newest frame wins, in a worker thread).
"""
