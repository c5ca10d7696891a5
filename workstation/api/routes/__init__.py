"""The API's routes, one module per resource; each ``router(ctx)`` builds its ``APIRouter``."""
