# Bimaxillary surgery: Le Fort I maxillary advancement with impaction, and a
# mandibular setback. The maxilla is cut from the skull by two planes given relative
# to named points (stomion, condyles); the part containing the upper centre is moved.
name: Le Fort I advance 3 mm + impact 2 mm, mandibular setback 4 mm
segments:
  - name: maxilla
    piece: skull
    cuts:
      - {point: stomion, normal: inferior, offset: [0, 0, 22]}
      - {point: condyles, normal: anterior, offset: [0, -12, 0]}
    seed: upper_centre
moves:
  - segment: maxilla
    translate: {anterior: 3, superior: 2}
  - segment: mandible
    translate: {posterior: 4}
