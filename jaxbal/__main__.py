from jaxbal._entry import main

main()
