"""Step 2 of STMR: RGB frame + the instruction's landmark words -> labelled masks for the map.

``types.py`` (Instance, Perception, the Perceptor protocol), ``matching.py`` (TF-IDF and the other
measured matchers), ``ground_truth.py`` (the simulator's perceptor), ``onnx_models.py`` (Grounding
DINO / OWL-ViT + SAM through onnxruntime; the only onnxruntime import) with ``manifest.py`` and the
pure ``model_io.py``, ``remote.py`` (a KServe v2 ground station; codec in ``kserve.py``),
``annotate.py`` (pictures of what was found), ``worker.py`` (the perception stage: newest frame
wins, in a worker thread) and ``in_child.py`` (a perceptor whose models live in a child process).
The fake ground station and the tiny stand-in models are test equipment in :mod:`flight_app.testing`.
"""
