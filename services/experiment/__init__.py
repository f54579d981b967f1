"""The collaborative picking experiment (HIP §IV.D): not a service but a client of the cell, which brings
the deploy file's services up in lockstep, one participant and strategy at a time, and reads its KPIs off
the bus."""
