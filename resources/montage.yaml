# The paper's 16 electrode positions (10-20 system), device 1 first.
# x, y: azimuthal equidistant projection of MNE's standard_1020 positions, head radius = 1
# (nose up, +x = right ear). Used by the head map and the BIDS export.
channels:
  - {name: C3, device: 1, x: -0.502, y: -0.089}
  - {name: Cz, device: 1, x: 0.003, y: -0.058}
  - {name: C4, device: 1, x: 0.515, y: -0.084}
  - {name: AF3, device: 1, x: -0.338, y: 0.771}
  - {name: AF4, device: 1, x: 0.351, y: 0.763}
  - {name: P3, device: 1, x: -0.369, y: -0.549}
  - {name: P4, device: 1, x: 0.383, y: -0.540}
  - {name: POz, device: 1, x: 0.001, y: -0.707}
  - {name: C5, device: 2, x: -0.770, y: -0.132}
  - {name: FC3, device: 2, x: -0.511, y: 0.193}
  - {name: CP3, device: 2, x: -0.449, y: -0.332}
  - {name: C1, device: 2, x: -0.243, y: -0.067}
  - {name: C2, device: 2, x: 0.256, y: -0.065}
  - {name: FC4, device: 2, x: 0.521, y: 0.198}
  - {name: CP4, device: 2, x: 0.465, y: -0.326}
  - {name: C6, device: 2, x: 0.779, y: -0.119}
