# The airports hierarchy (Moore and Baird 1999) over the paper's 5x5x4 goal sets: within 0.5 m of the exit each fine
# option drives by its own values, farther out by those of the 3x3x2 coarse option that holds most of its goal set
_target_: ta_torch.partition.Airports
n_u: 5
n_h: 5
n_v: 4
coarse_n_u: 3
coarse_n_h: 3
coarse_n_v: 2
band: 0.5                # metres before the exit edge, along the tile, where the fine options drive
