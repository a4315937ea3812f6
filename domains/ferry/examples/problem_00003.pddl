(define (problem ferry_3)
  (:domain ferry)
  (:objects
    l1 l2 - location
    c1 c2 - car)
  (:init
    (empty-ferry)
    (at-ferry l1)
    (at c1 l2)
    (at c2 l1))
  (:goal (and (at c1 l1) (at c2 l2)))
)
