(define (problem miconic_3)
  (:domain miconic)
  (:objects
    f1 f2 - floor
    p1 p2 - passenger)
  (:init
    (lift-at f1)
    (above f1 f2)
    (origin p1 f2)
    (origin p2 f1)
    (destin p1 f1)
    (destin p2 f2))
  (:goal (and (served p1) (served p2)))
)
