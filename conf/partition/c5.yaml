# 5x5x4 = 100 goal sets per region (the coarseness experiment; c5 is the paper's partition)
_target_: ta_torch.partition.Partition
n_u: 5
n_h: 5
n_v: 4
