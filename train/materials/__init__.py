"""Material library (paper III-A.1, A.2): nutsedge templates and turf background patches."""
