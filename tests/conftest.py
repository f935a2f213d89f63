import torch as th

# One thread: the CI machine has 2 cores and small networks gain nothing from more.
th.set_num_threads(1)
