# A random track (random_tracks.random_tiles): ta-torch track=random track.n_tiles=40 track.seed=7 [track.closed=true]
# The same n_tiles, seed and closed give the same tiles; no two tiles overlap; about 3 straights in 4 on an open
# course (laps need more turns to close in exactly n_tiles tiles). Laps have an even number of tiles, 4 or more.
name: random_${.n_tiles}_${.seed}
n_tiles: 40              # 1 to 400 tiles
seed: 0                  # the track's own seed (not the learners' top-level seed)
closed: null             # null: the seed chooses a lap or an open course (a lap when n_tiles allows one, half the time)
tiles: ${ta_torch.random_tiles:${.n_tiles},${.seed},${.closed}}
start: [0.0, 0.0, 0.0]   # x (m), y (m), heading (degrees)
