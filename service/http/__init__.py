"""The HTTP layer: the FastAPI app (``POST /localize``), its routes, form parsing, response
mapping, auth, middleware, metrics and the uvicorn process setup. Only ``service.commands``
(``serve``, ``openapi``) and tests import it; the composition it serves
(:mod:`service.localize`) knows nothing of HTTP."""
