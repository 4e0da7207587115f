# 7x7x4 = 196 goal sets per region (the coarseness experiment; c5 is the paper's partition)
_target_: ta_torch.partition.Partition
n_u: 7
n_h: 7
n_v: 4
