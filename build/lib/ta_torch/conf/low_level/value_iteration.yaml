_target_: ta_torch.learners.ValueIteration
max_sweeps: 300      # per block (a tile of the track, or an option frame)
tol: 0.001           # steps: stop a block when no value moves more than this
chunk_nodes: 16384   # nodes per sparse transition matrix (memory bound)
