"""Drake LeafSystems of the cell, one per file."""
