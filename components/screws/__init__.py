"""Screw detection (paper Sec. II-B): Hough circles propose, an Xception-style CNN decides, the
laser range finders tell loose from recessed from ok."""
