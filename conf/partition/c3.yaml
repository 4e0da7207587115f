# 3x3x2 = 18 goal sets per region (the coarseness experiment; c5 is the paper's partition)
_target_: ta_torch.partition.Partition
n_u: 3
n_h: 3
n_v: 2
