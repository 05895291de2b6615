"""Test equipment that ships with the app, like httpx's MockTransport and structlog.testing: fakes
for the boundaries, for tests, demos and benchmarks. No production module imports this package (a
test checks it).

* :mod:`~flight_app.testing.http`: the loopback HTTP server harness the fakes share.
* :mod:`~flight_app.testing.llm`: a fake OpenAI-compatible LLM server with scripted and hostile replies.
* :mod:`~flight_app.testing.ground_station`: a fake KServe v2 ground station for remote perception.
* :mod:`~flight_app.testing.models`: tiny generated ONNX models with the real exports' tensor names
  and shapes (needs the ``onnx`` package: ``pip install 'flight-app[testing]'``).
* :mod:`~flight_app.testing.clock`: a clock that moves only when told to.
"""
