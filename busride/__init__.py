"""busride: city buses as road-roughness probes.

This package is the product's front door: the ``busride`` command line (`busride.cli`), the wire
contract every component speaks (`busride.wire`), and the wiring that runs the stages together
(`busride.demo`, `busride.run`). The components live in the top-level packages ``edge``,
``ingest``, ``pipeline`` and ``storage``; the science core is ``pipeline.science``.
"""

__version__ = "0.1.0"
