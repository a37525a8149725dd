# A plan file may also name a preset: Le Fort I advancement of 4 mm with 2 mm impaction.
preset: lefort1
amount: 4
params: {impaction: 2}
