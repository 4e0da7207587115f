# 3x3x2 = 18 goal sets per region (the coarseness experiment: single, c3, paper, c7)
_target_: ta_torch.partition.Partition
n_u: 3
n_h: 3
n_v: 2
