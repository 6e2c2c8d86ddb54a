# The plugin must be imported before any detectron2 submodule that needs detectron2._C
# (see detic_memory/compat.py); importing it here makes every test module safe.
import detic_memory  # noqa: F401
