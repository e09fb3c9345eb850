"""Model families. Importing this package registers them all in :mod:`hpe_train.models.registry`."""

from hpe_train.models.registry import create_model, get_entry, list_models, register_model

__all__ = ["create_model", "get_entry", "list_models", "register_model"]

# Registration order is the order `hpe-train profile --list` shows.
from hpe_train.models import handseg  # noqa: E402,F401
from hpe_train.models import crossinfonet  # noqa: E402,F401
from hpe_train.models import crossinfomobilenet  # noqa: E402,F401
