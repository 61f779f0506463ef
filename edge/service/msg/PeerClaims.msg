# A vehicle's state of the distributed target auction (edge.core.allocation.auction), broadcast every
# allocation round (key .../<id>/claims). For every target it knows: the highest price bid for it and the
# vehicle that bid it. The three arrays are parallel, one entry a target, target ids ascending.
PeerHeader header
uint32 epoch               # the allocation epoch: a larger (epoch, epoch_origin) restarts the auction
uint16 epoch_origin        # the vehicle that started that epoch (0 with epoch 0: the first one)
uint64[] target_ids        # target-map track ids (edge.core.estimation.targets)
float64[] prices_s         # seconds of value; float64 so every daemon compares the very same number
uint16[] winners           # vehicle id of the highest bid; 65535: none (a warm-start price)
uint64[] serviced          # targets known to be serviced (a grow-only set)
PeerRefutation[] refuted   # targets the sender refutes now (out of its allocation until a newer fix)
uint8[6] tag
