"""The designer's studio (``s2ms studio``): a local web app from sketch to editable surface.

:func:`~.app.create_app` builds the ASGI app (FastAPI) over the project's own parts: the model
loader and constrained generation for ``/api/predict``, the skeleton rules and the decoder (with
its repair) in a pool of worker processes for ``/api/decode``, and its writers for the downloads.
The page (``web/app``) draws with three.js from ``web/node_modules`` (``npm ci`` at set-up, pinned
by ``web/package-lock.json``). See the README's designers' section.
"""
