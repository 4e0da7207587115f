_target_: ta_torch.partition.Partition
n_u: 1
n_h: 1
n_v: 1
