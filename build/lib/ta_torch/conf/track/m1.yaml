name: m1
tiles: ${ta_torch.standard_tiles:${.name}}   # the standard track's tiles (ta_torch.track.STANDARD_TRACKS)
start: [0.0, 0.0, 0.0]   # x (m), y (m), heading (degrees)
closed: null             # null: detect; true/false: require a lap / an open course
