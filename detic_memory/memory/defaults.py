"""The memories' defaults, defined once: the memory classes take them as their arguments' defaults and the config
keys that set them (``MODEL.MEMORY.*``, :func:`detic_memory.add_detic_memory_config`) start from them."""

CELL_SIZE = 0.2  # metres per ground-plane cell (the paper's)
UP_AXIS = "z"  # the world's up axis: the ground plane is normal to it
MAX_DEPTH = 10.0  # metres: depth beyond it is no return
SCORE_THRESH = 0.3  # tau_s: detections scoring above it are written (Eq. 4)
DEPTH_TOLERANCE = 0.5  # metres around a box's median depth that its object owns (box-only detections)
MAX_CELLS = 4_000_000  # cells a stream's memory holds at most (160,000 m^2 at 0.2 m cells)
ON_FULL_MODES = ("evict", "error")  # what a write past MAX_CELLS does
ON_FULL = "evict"
EVICT_FRACTION = 0.1  # of MAX_CELLS, freed beyond what the write needs when a full memory evicts
BOX_WRITES = ("auto", "grid", "dense")  # the box write's algorithm (detic_memory.memory.box_write.algorithm)
BOX_WRITE = "auto"
BOX_WRITE_MAX_MIB = 64.0  # the dense box write's working memory at most (it takes the boxes in chunks that fit)
