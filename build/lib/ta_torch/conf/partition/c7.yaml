# 7x7x4 = 196 goal sets per region (the coarseness experiment: single, c3, paper, c7)
_target_: ta_torch.partition.Partition
n_u: 7
n_h: 7
n_v: 4
