"""Distribution-flow components (paper §4.2), composed in light-transport order by :mod:`.compose`."""
