"""The code location ``workspace.yaml`` and ``dagster code-server`` load: the Definitions of the store
``HOWTO3D_STORE`` names, with its recorded settings (see :meth:`pipeline.settings.Settings.from_env`)."""

from assets.definitions import load_definitions

defs = load_definitions()
