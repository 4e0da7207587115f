# The airports hierarchy over 7x7x4 goal sets: the 3x3x2 coarse options farther than 0.5 m from the exit
_target_: ta_torch.partition.Airports
n_u: 7
n_h: 7
n_v: 4
coarse_n_u: 3
coarse_n_h: 3
coarse_n_v: 2
band: 0.5                # metres before the exit edge, along the tile, where the fine options drive
