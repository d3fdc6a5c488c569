"""What the layouts stage writes and the M ceiling reads: a contract between datagen (which makes
the singulated layouts) and maskrg (which scores them), packages that may not import each other.
"""

HEAPS_FILE = "layout_heaps.json"  # in the dataset folder: scene index -> heap, part, its size
LAYOUT_SPLIT = "test"  # every layout is in the dataset's test split
